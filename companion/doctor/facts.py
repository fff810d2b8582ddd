"""What `companion doctor` measured (pure data; :mod:`companion.doctor.probe` fills it,
:mod:`companion.doctor.checks` judges it). ``None`` is "not measured"."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field


@dataclass(frozen=True)
class LinkFacts:
    url: str
    error: str = ""  # why there is no link ("" = an autopilot heartbeat arrived)
    flavour: str = ""  # px4 | ardupilot
    system_id: int = 0
    component_id: int = 0
    flight_sw_version: int | None = None  # AUTOPILOT_VERSION, None: not answered
    mode_name: str = "?"
    mode_kind: str = ""  # companion.link.autopilot.ModeKind value
    armed: bool = False


@dataclass(frozen=True)
class StreamFacts:
    """One telemetry stream the daemon requests, as measured after the request."""

    message: str
    requested_hz: float
    count: int  # messages in the measuring window
    span_s: float  # autopilot seconds between the first and the last of them
    max_gap_s: float | None = None  # largest autopilot-time gap (time-stamped streams)

    @property
    def rate_hz(self) -> float | None:
        if self.count < 2 or self.span_s <= 0.0:
            return None
        return (self.count - 1) / self.span_s


@dataclass(frozen=True)
class HoverFacts:
    throttle: float | None  # the daemon's hover measurement (median, steady window)
    samples: int
    problem: str  # why not measured ("" when measured)


@dataclass(frozen=True)
class ClockFacts:
    timesync_sent: int
    timesync_rtt_s: tuple[float, ...]  # round trips of the TIMESYNC answers
    rate: float | None  # d autopilot / d local (ClockMap)
    rejected: int  # time jumps the clock map refused
    attitude_lag_s: float | None  # ATTITUDE's time_boot behind TIMESYNC's, median


@dataclass(frozen=True)
class CameraFacts:
    source: str
    error: str = ""  # cannot open / stopped ("" = delivered)
    frames: int = 0  # processed by the daemon's frame processor
    wall_s: float = 0.0  # local seconds from the first to the last processed frame
    source_frames: int | None = None  # from the stream's sequence numbers (drops included)
    sizes: Mapping[tuple[int, int], int] = field(default_factory=dict)  # (w, h) -> frames
    stamped: int = 0  # frames with a capture time from the stream
    latency_s: tuple[float, ...] = ()  # autopilot time at receive - capture time
    seen: int = 0  # frames in which the whole target was found
    miss_reasons: Mapping[str, int] = field(default_factory=dict)
    process_s: tuple[float, ...] = ()  # detection + bearings per frame
    # receive - the driver's capture time (V4L2 buffer timestamps, local clock), per frame
    driver_latency_s: tuple[float, ...] = ()

    @property
    def fps(self) -> float | None:
        n = self.source_frames if self.source_frames is not None else self.frames
        if self.frames < 2 or self.wall_s <= 0.0:
            return None
        return (n - 1) / self.wall_s


@dataclass(frozen=True)
class HostFacts:
    cpus: int
    load_avg_1min: float | None
    idle_fraction: float | None  # of all cores over the measuring window (/proc/stat)
    tlog_path: str  # "" = no tlog
    tlog_dir_free_mb: float | None
    tlog_existing_mb: float  # this tlog and its kept predecessors
    link_bytes_per_s: float | None  # MAVLink received, for the tlog's growth


@dataclass(frozen=True)
class Facts:
    link: LinkFacts
    streams: tuple[StreamFacts, ...] = ()
    optional_seen: tuple[str, ...] = ()  # LOCAL_POSITION_NED, RC_CHANNELS, EKF_STATUS_REPORT
    has_position: bool | None = None
    rc_throttle_us: int | None = None
    params: Mapping[str, float] = field(default_factory=dict)  # name -> value as read
    params_asked: tuple[str, ...] = ()
    hover: HoverFacts | None = None
    clock: ClockFacts | None = None
    camera: CameraFacts | None = None
    host: HostFacts | None = None
    window_s: float = 0.0
