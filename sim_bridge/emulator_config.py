"""The emulator's sections of a scenario YAML -> frozen dataclasses, validated at load.

Sections read here: ``autopilot``, ``link``, ``camera``, ``faults``, ``status``. The world
(``vehicle``, ``target``, ``initial``, ``sensing``, ``wind``) is
:func:`sim_bridge.world_config.load_world`'s; ``controller`` is the companion's; any
other top-level key is refused. Inside a section unknown keys, wrong types and
out-of-range values are refused with an :class:`EmulatorConfigError` naming the file,
the key and the reason. Camera rate and latency are ``sensing.camera_rate_hz`` /
``sensing.camera_latency_s`` (with ``camera_latency_jitter_s`` and ``frame_drop_prob``:
``sim_bridge.frame_timing``, as ``sim-bridge simulate``) and the reported attitude error
is ``sensing.attitude_bias_deg`` (one place for each).

With no file, :data:`DEFAULT_SCENARIO` is the paper's geometry (m = 5 kg, four marks at
(0, +-0.5, -3 +- 0.5) NED, normal (1, 0, 0), start (-4.5, -2, -4) hovering, forward
camera) with ArduCopter-SITL realism (drag 0.245 1/s, PX4-like rate PID with motor lag,
true hover throttle 0.365 against a reported 0.39; 0.369 at MOT_THST_EXPO 0.65 for the
ArduPilot flavour; attitude estimate off by 0.1/0.1/1 deg).
"""

from __future__ import annotations

import copy
import os
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

from companion.configtools import ConfigError, build, load_yaml, mavlink_url_problem
from companion.link.signing import load_key
from sim_bridge.faults import FaultSchedule, fault_event_from_mapping

FLAVOURS = ("px4", "ardupilot")
DEFAULT_URL = {"px4": "udpout:127.0.0.1:14540", "ardupilot": "tcpin:127.0.0.1:5760"}
DEFAULT_START_MODE = {"px4": "hold", "ardupilot": "loiter"}
#: estimator start-up after power-on, when starting disarmed (PX4 SIH: ~35 s before
#: ATTITUDE streams and arming is allowed; ArduPilot streams at once)
DEFAULT_BOOT_S = {"px4": 35.0, "ardupilot": 0.0}
#: an RC receiver by default? PX4 SITL has none (as measured); the ArduPilot default is a
#: pilot's RC with the throttle stick centred (SITL's own RC3 sits at 1000 us: descends)
DEFAULT_RC_CONNECTED = {"px4": False, "ardupilot": True}
WORLD_SECTIONS = ("vehicle", "target", "initial", "sensing", "wind")
OTHER_SECTIONS = ("controller", "simulation", "basin", "name", "description", "duration_s")
OUR_SECTIONS = ("autopilot", "link", "camera", "faults", "status")

G = 9.81
MASS = 5.0


def _motor_max_N(hover_throttle: float, expo: float) -> float:
    frac = (1.0 - expo) * hover_throttle + expo * hover_throttle**2
    return MASS * G / 4.0 / frac


#: vehicle section per flavour for the built-in scenario (SITL realism)
DEFAULT_VEHICLE: dict[str, dict[str, Any]] = {
    "px4": {"mass_kg": MASS, "inertia_kg_m2": [0.1, 0.1, 0.18], "drag_1_s": 0.245,
            "rate_loop": "pid", "motor_tau_s": 0.02, "thrust_expo": 0.0,
            "max_thrust_per_motor_N": _motor_max_N(0.365, 0.0)},
    "ardupilot": {"mass_kg": MASS, "inertia_kg_m2": [0.1, 0.1, 0.18], "drag_1_s": 0.245,
                  "rate_loop": "pid", "motor_tau_s": 0.02, "thrust_expo": 0.65,
                  "max_thrust_per_motor_N": _motor_max_N(0.369, 0.65)},
}

DEFAULT_SCENARIO: dict[str, Any] = {
    "target": {"marks_W_m": [[0.0, 0.5, -3.5], [0.0, -0.5, -3.5], [0.0, -0.5, -2.5],
                             [0.0, 0.5, -2.5]],
               "normal_W": [1.0, 0.0, 0.0]},
    "initial": {"p_W_m": [-4.5, -2.0, -4.0], "euler_deg": [0.0, 0.0, 0.0]},
    "sensing": {"camera_rate_hz": 30.0, "attitude_bias_deg": [0.1, -0.1, 1.0],
                "physics_rate_hz": 1000.0},
    "camera": {"mount": "forward"},
}


def default_scenario(flavour: str) -> dict[str, Any]:
    """The built-in scenario for a flavour (a fresh deep copy)."""
    d = copy.deepcopy(DEFAULT_SCENARIO)
    d["vehicle"] = copy.deepcopy(DEFAULT_VEHICLE[flavour])
    d["autopilot"] = {"flavour": flavour}
    return d


#: The emulator sections are malformed (file, key and reason in the message).
EmulatorConfigError = ConfigError


@dataclass(frozen=True)
class AutopilotConfig:
    flavour: str = "px4"
    system_id: int = 1
    component_id: int = 1
    start_armed: bool = True
    start_mode: str = ""  # "" = flavour default (px4: hold, ardupilot: loiter)
    hover_throttle_reported: float = 0.39  # MPC_THR_HOVER / MOT_THST_HOVER
    params: Mapping[str, float] = field(default_factory=dict)  # modelled-param overrides
    stream_rates_hz: Mapping[str, float] = field(default_factory=dict)  # by message name
    max_rate_rad_s: float = 20.0  # rate setpoints are clipped to this (strict: rejected)
    home_lat_lon_alt: tuple[float, float, float] | None = None
    boot_s: float | None = None  # None: DEFAULT_BOOT_S when starting disarmed, else 0
    rc_connected: bool | None = None  # None: DEFAULT_RC_CONNECTED of the flavour
    rc_throttle_us: float = 1500.0  # RC3 (throttle stick) when an RC is connected
    # stricter than the firmware (off = as the firmware):
    strict_offboard_entry: bool = False  # PX4: OFFBOARD only after > 2 Hz during >= 1 s
    strict_setpoints: bool = False  # PX4: NaN / out-of-range setpoints rejected
    strict_params: bool = False  # PARAM_SET outside the parameter's range refused


@dataclass(frozen=True)
class LinkConfig:
    url: str = ""  # "" = flavour default (udpout:127.0.0.1:14540 / tcpin:127.0.0.1:5760)
    tlog: str = ""  # path of a tlog of everything sent and received ("" = none)
    signing_key: str = ""  # MAVLink 2 signing key file (`companion keygen`); "" = off
    signing_link_id: int = 0  # signing link id of what we send, 0..255


@dataclass(frozen=True)
class CameraConfig:
    enabled: bool = True
    calibration: str = ""  # OpenCV or ROS camera_info YAML; "" = built-in 640x480 f=500
    width_px: int = 0  # 0 = the calibration's; otherwise rescaled (same aspect ratio)
    height_px: int = 0
    mount: str = "forward"  # forward | downward
    mount_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    p_B_cam_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    exposure_s: float = 0.0
    noise_sigma: float = 0.0  # grey levels
    jpeg_quality: int = 90
    mjpeg_host: str = "127.0.0.1"
    mjpeg_port: int = 8554  # 0 = any free port (printed at start)
    target: str = "dots"  # dots | aruco
    mark_radius_m: float = 0.05
    aruco_dictionary: str = "DICT_4X4_50"
    aruco_id: int = 0
    aruco_corners: tuple[int, int, int, int] = (1, 0, 3, 2)  # marks as TL, TR, BR, BL
    seed: int = 0
    timestamp_header: str = "X-Timestamp-Us"  # the MJPEG part header of the capture time


@dataclass(frozen=True)
class StatusConfig:
    path: str = ""  # JSON status file, rewritten every period_s of wall time
    period_s: float = 1.0
    truth_log: str = ""  # ground-truth CSV
    truth_rate_hz: float = 100.0
    frames_log: str = ""  # per-frame CSV: seq, capture time, pose


@dataclass(frozen=True)
class EmulatorConfig:
    autopilot: AutopilotConfig
    link: LinkConfig
    camera: CameraConfig
    faults: FaultSchedule
    status: StatusConfig
    source: str = "<dict>"

    @property
    def url(self) -> str:
        return self.link.url or DEFAULT_URL[self.autopilot.flavour]

    @property
    def start_mode(self) -> str:
        return self.autopilot.start_mode or DEFAULT_START_MODE[self.autopilot.flavour]

    @property
    def boot_s(self) -> float:
        """Seconds after boot before the estimator's outputs stream and arming is allowed
        (a start armed in flight is a vehicle booted long ago: 0)."""
        a = self.autopilot
        if a.boot_s is not None:
            return a.boot_s
        return 0.0 if a.start_armed else DEFAULT_BOOT_S[a.flavour]

    @property
    def rc_throttle_us(self) -> float | None:
        """The RC throttle channel, ``None`` without an RC receiver."""
        a = self.autopilot
        rc = DEFAULT_RC_CONNECTED[a.flavour] if a.rc_connected is None else a.rc_connected
        return a.rc_throttle_us if rc else None


def _section(cls: type, name: str, raw: Any, src: str) -> Any:
    return build(cls, raw, src, name)


def _check(cond: bool, src: str, key: str, reason: str) -> None:
    if not cond:
        raise ConfigError(src, key, reason)


def _validate(c: EmulatorConfig, src: str) -> None:
    a, cam, st = c.autopilot, c.camera, c.status
    _check(a.flavour in FLAVOURS, src, "autopilot.flavour", f"{a.flavour!r} not in {FLAVOURS}")
    _check(1 <= a.system_id <= 255, src, "autopilot.system_id", "must be in 1..255")
    _check(1 <= a.component_id <= 255, src, "autopilot.component_id", "must be in 1..255")
    _check(0.05 < a.hover_throttle_reported < 0.95, src, "autopilot.hover_throttle_reported",
           "must be in (0.05, 0.95)")
    _check(a.max_rate_rad_s > 0.0, src, "autopilot.max_rate_rad_s", "must be > 0")
    _check(a.boot_s is None or 0.0 <= a.boot_s <= 600.0, src, "autopilot.boot_s",
           "must be in [0, 600] s")
    _check(800.0 <= a.rc_throttle_us <= 2200.0, src, "autopilot.rc_throttle_us",
           "must be in [800, 2200] us")
    for k, hz in a.stream_rates_hz.items():
        _check(0.0 <= hz <= 1000.0, src, f"autopilot.stream_rates_hz.{k}", "must be 0..1000 Hz")
    _check(cam.mount in ("forward", "downward"), src, "camera.mount",
           f"{cam.mount!r} is not 'forward' or 'downward'")
    _check(cam.target in ("dots", "aruco"), src, "camera.target", "must be 'dots' or 'aruco'")
    _check(cam.width_px >= 0 and cam.height_px >= 0, src, "camera.width_px", "must be >= 0")
    _check((cam.width_px == 0) == (cam.height_px == 0), src, "camera.height_px",
           "give both width_px and height_px, or neither")
    _check(0.0 <= cam.exposure_s <= 0.1, src, "camera.exposure_s", "must be in [0, 0.1] s")
    _check(0.0 <= cam.noise_sigma <= 100.0, src, "camera.noise_sigma", "must be in [0, 100]")
    _check(1 <= cam.jpeg_quality <= 100, src, "camera.jpeg_quality", "must be in 1..100")
    _check(0 <= cam.mjpeg_port <= 65535, src, "camera.mjpeg_port", "must be in 0..65535")
    _check(cam.mark_radius_m > 0.0, src, "camera.mark_radius_m", "must be > 0")
    _check(sorted(cam.aruco_corners) == [0, 1, 2, 3], src, "camera.aruco_corners",
           "must be a permutation of [0, 1, 2, 3]")
    _check(0 <= c.link.signing_link_id <= 255, src, "link.signing_link_id", "must be 0..255")
    if c.link.url:
        why = mavlink_url_problem(c.link.url)
        _check(why is None, src, "link.url", why or "")
    if c.link.signing_key:
        load_key(c.link.signing_key, "link.signing_key")  # refused now, with the reason
    _check(st.period_s > 0.0, src, "status.period_s", "must be > 0")
    _check(0.0 < st.truth_rate_hz <= 1000.0, src, "status.truth_rate_hz", "must be in (0, 1000]")
    if cam.calibration:
        _check(os.path.isfile(cam.calibration), src, "camera.calibration",
               f"file {cam.calibration!r} not found")


def _resolve(path: str, base_dir: str) -> str:
    if not path or os.path.isabs(path):
        return path
    return os.path.normpath(os.path.join(base_dir, path))


def load_emulator(path_or_dict: str | os.PathLike[str] | Mapping[str, Any] | None,
                  flavour: str | None = None) -> tuple[EmulatorConfig, dict[str, Any]]:
    """Load the emulator sections; returns the config and the whole document (for
    :func:`sim_bridge.world_config.load_world`). ``None`` gives the built-in scenario.
    ``flavour`` (the ``--autopilot`` option) overrides ``autopilot.flavour``; with the
    built-in scenario it also picks the flavour's vehicle. Relative paths in the file
    (calibration, logs) are relative to the file's folder."""
    if flavour is not None and flavour not in FLAVOURS:
        raise ConfigError("--autopilot", "", f"{flavour!r} not in {FLAVOURS}")
    base = os.getcwd()
    if path_or_dict is None:
        src, doc = "<built-in scenario>", default_scenario(flavour or "px4")
    elif isinstance(path_or_dict, Mapping):
        src, doc = "<dict>", copy.deepcopy(dict(path_or_dict))
    else:
        src = os.fspath(path_or_dict)
        base = os.path.dirname(os.path.abspath(src))
        doc = load_yaml(src)
    known = (*WORLD_SECTIONS, *OTHER_SECTIONS, *OUR_SECTIONS)
    for k in doc:
        if k not in known:
            raise ConfigError(src, k, f"unknown section (known: {', '.join(known)})")
    ap_raw = dict(doc.get("autopilot") or {})
    if flavour is not None:
        ap_raw["flavour"] = flavour
    autopilot = _section(AutopilotConfig, "autopilot", ap_raw, src)
    link = _section(LinkConfig, "link", doc.get("link"), src)
    camera = _section(CameraConfig, "camera", doc.get("camera"), src)
    status = _section(StatusConfig, "status", doc.get("status"), src)
    camera = replace(camera, calibration=_resolve(camera.calibration, base))
    link = replace(link, tlog=_resolve(link.tlog, base),
                   signing_key=_resolve(link.signing_key, base))
    status = replace(status, path=_resolve(status.path, base),
                      truth_log=_resolve(status.truth_log, base),
                      frames_log=_resolve(status.frames_log, base))
    faults = _faults(doc.get("faults"), src)
    cfg = EmulatorConfig(autopilot, link, camera, faults, status, src)
    _validate(cfg, src)
    return cfg, doc


def _faults(raw: Any, src: str) -> FaultSchedule:
    if raw is None:
        return FaultSchedule()
    seed = 0
    events_raw = raw
    if isinstance(raw, Mapping):
        unknown = sorted(set(raw) - {"seed", "events"})
        if unknown:
            raise ConfigError(src, f"faults.{unknown[0]}", "unknown key (known: events, seed)")
        seed = raw.get("seed", 0)
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise ConfigError(src, "faults.seed", "expected an integer")
        events_raw = raw.get("events") or []
    if not isinstance(events_raw, list):
        raise ConfigError(src, "faults", "expected a list of events")
    events = []
    for i, e in enumerate(events_raw):
        try:
            events.append(fault_event_from_mapping(e))
        except (ValueError, TypeError) as exc:
            raise ConfigError(src, f"faults[{i}]", str(exc)) from exc
    return FaultSchedule(tuple(events), seed)
