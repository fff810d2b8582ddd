"""PX4 / ArduPilot profiles (pure): which modes the daemon asks for, what a heartbeat
means, how a thrust in newtons becomes the normalised throttle each autopilot expects,
and which streams and parameters the daemon needs.

- PX4 (v1.14): control mode OFFBOARD (``custom_mode = 6 << 16``), safe mode Hold
  (AUTO 4 / LOITER 3, ``4 << 16 | 3 << 24``) or Position (POSCTL 3). Main modes
  (``px4_custom_mode.h``): 1 MANUAL, 2 ALTCTL, 3 POSCTL, 4 AUTO (sub 1 READY, 2 TAKEOFF,
  3 LOITER = Hold, 4 MISSION, 5 RTL, 6 LAND, 8 FOLLOW_TARGET, 9 PRECLAND), 5 ACRO,
  6 OFFBOARD, 7 STABILIZED, 8 RATTITUDE. Mode changes by ``MAV_CMD_DO_SET_MODE``
  (param1 = 1 custom, param2 main, param3 sub). The hover throttle parameter is
  ``MPC_THR_HOVER``. The daemon pre-streams setpoints before it asks for OFFBOARD.
- ArduPilot (Copter 4.x): control mode GUIDED_NOGPS (20), safe mode BRAKE (17), ALT_HOLD
  (2) or LOITER (5) (:mod:`companion.link.safemode` chooses; ALT_HOLD and LOITER follow
  the throttle stick). ``GUID_OPTIONS`` bit 3 (8) makes SET_ATTITUDE_TARGET's thrust a
  throttle, not a climb-rate demand: the daemon sets it and checks the PARAM_VALUE echo
  before it engages.
  ArduPilot sends no telemetry until asked (REQUEST_DATA_STREAM / SET_MESSAGE_INTERVAL).
  The hover throttle parameter is ``MOT_THST_HOVER``.

SET_ATTITUDE_TARGET is sent with type_mask 128 (attitude ignored): body rates in rad/s
and the collective throttle in 0..1.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import Enum

import numpy as np

TYPE_MASK_RATES_THRUST = 128  # ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
GUID_OPTIONS_THRUST_IS_THRUST = 8
#: ArduCopter's GUID_TIMEOUT the daemon sets (s): this long after the last setpoint
#: GUIDED_NOGPS levels the vehicle and holds its altitude. The default 3 s flies a dead
#: daemon's last rates and throttle for 3 s (0.8 m of drift measured on SITL); 0.5 s is
#: 25 missed setpoints at 50 Hz, so a vehicle whose daemon died holds altitude within 1 s
GUID_TIMEOUT_S = 0.5
#: PX4's COM_OBL_RC_ACT the daemon sets: 5 = Hold on offboard loss. PX4's default 0
#: (Position) descends and lands without RC when the daemon dies (measured on SIH)
COM_OBL_RC_ACT_HOLD = 5
MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32 = 6, 9
HOVER_THROTTLE_MIN, HOVER_THROTTLE_MAX = 0.05, 0.9  # a hover throttle ThrustMap accepts


class Flavour(Enum):
    PX4 = "px4"
    ARDUPILOT = "ardupilot"


class ModeKind(Enum):
    """What a heartbeat's mode means for the daemon."""

    CONTROL = "control"  # OFFBOARD / GUIDED_NOGPS: setpoints (ours or another's) fly it
    SAFE = "safe"  # the chosen safe mode (Hold / BRAKE ...): the autopilot holds it
    HOLD = "hold"  # another mode that holds the vehicle (LOITER, GUIDED, POSCTL, ...):
    # the hover is measured and an engage starts from it
    OTHER = "other"  # anything else (manual, land, auto missions, ...)


@dataclass(frozen=True)
class ModeRequest:
    """A ``MAV_CMD_DO_SET_MODE`` command's parameters."""

    name: str
    param1: float
    param2: float
    param3: float


@dataclass(frozen=True)
class StreamRequest:
    """One telemetry stream the daemon needs, by message name and rate."""

    message: str
    message_id: int
    rate_hz: float


@dataclass(frozen=True)
class HeartbeatView:
    """The parts of an autopilot HEARTBEAT the daemon uses."""

    mode_name: str
    kind: ModeKind
    armed: bool


_PX4_MODES = {(1, 0): "MANUAL", (2, 0): "ALTCTL", (3, 0): "POSCTL", (4, 1): "READY",
              (4, 2): "TAKEOFF", (4, 3): "HOLD", (4, 4): "MISSION", (4, 5): "RTL",
              (4, 6): "LAND", (4, 8): "FOLLOW_TARGET", (4, 9): "PRECLAND", (5, 0): "ACRO",
              (6, 0): "OFFBOARD", (7, 0): "STABILIZED", (8, 0): "RATTITUDE"}
_APM_MODES = {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER",
              6: "RTL", 9: "LAND", 16: "POSHOLD", 17: "BRAKE", 20: "GUIDED_NOGPS"}
#: safe modes a config may name (the first is the default); companion.link.safemode
#: chooses among them by the sensors and the RC throttle
SAFE_MODES = {Flavour.PX4: ("HOLD", "POSCTL"), Flavour.ARDUPILOT: ("BRAKE", "ALT_HOLD",
                                                                   "LOITER")}
#: modes in which the autopilot (or another controller) holds the vehicle: the hover is
#: measured there and an engage starts from them (the control mode itself only with a
#: take-over, docs/daemon.md#hand-over)
HOLD_MODES = {Flavour.PX4: ("HOLD", "POSCTL"),
              Flavour.ARDUPILOT: ("LOITER", "BRAKE", "GUIDED", "ALT_HOLD")}
_REQUEST = {
    "OFFBOARD": ModeRequest("OFFBOARD", 1.0, 6.0, 0.0),
    "HOLD": ModeRequest("HOLD", 1.0, 4.0, 3.0),
    "POSCTL": ModeRequest("POSCTL", 1.0, 3.0, 0.0),
    "GUIDED_NOGPS": ModeRequest("GUIDED_NOGPS", 1.0, 20.0, 0.0),
    "LOITER": ModeRequest("LOITER", 1.0, 5.0, 0.0),
    "BRAKE": ModeRequest("BRAKE", 1.0, 17.0, 0.0),
    "ALT_HOLD": ModeRequest("ALT_HOLD", 1.0, 2.0, 0.0),
}

# message ids (common dialect)
MSG_ATTITUDE = 30
MSG_ATTITUDE_QUATERNION = 31
MSG_HIGHRES_IMU = 105
MSG_ATTITUDE_TARGET = 83
MSG_CAMERA_TRIGGER = 112
MSG_TIMESYNC = 111
MSG_LOCAL_POSITION_NED = 32
MSG_RC_CHANNELS = 65
MSG_VFR_HUD = 74
#: VFR_HUD's requested rate: the sink monitor's samples (companion.daemon.sink)
SINK_SAMPLE_HZ = 20.0

#: MAVLink's FIRMWARE_VERSION_TYPE, the low byte of a packed firmware version
#: (AUTOPILOT_VERSION.flight_sw_version, ULog's ver_sw_release): the name below each limit
#: (dev 0, alpha 64, beta 128, rc 192); 255 is a release, named by nothing
RELEASE_TYPES = ((64, " dev"), (128, " alpha"), (192, " beta"), (255, " rc"))


def sw_version(packed: int) -> tuple[int, int, int, int]:
    """(major, minor, patch, type) of a packed firmware version."""
    v = int(packed)
    return (v >> 24) & 0xFF, (v >> 16) & 0xFF, (v >> 8) & 0xFF, v & 0xFF


def sw_version_text(ver: tuple[int, int, int, int]) -> str:
    """``v1.15.2`` plus the release type (:data:`RELEASE_TYPES`), e.g. ``v1.15.0 beta``."""
    kind = next((s for lim, s in RELEASE_TYPES if ver[3] < lim), "")
    return f"v{ver[0]}.{ver[1]}.{ver[2]}{kind}"
MSG_EKF_STATUS_REPORT = 193


@dataclass(frozen=True)
class AutopilotProfile:
    """Everything flavour-specific the daemon needs (pure data + pure functions)."""

    flavour: Flavour
    safe_mode: str = ""  # the safe mode in use ("" = the flavour's first, SAFE_MODES)

    def __post_init__(self) -> None:
        if self.safe_mode and self.safe_mode not in SAFE_MODES[self.flavour]:
            raise ValueError(f"safe mode {self.safe_mode!r} is not one of "
                             f"{list(SAFE_MODES[self.flavour])} for {self.flavour.value}")

    # --- modes ---------------------------------------------------------------
    @property
    def control_mode(self) -> str:
        return "OFFBOARD" if self.flavour is Flavour.PX4 else "GUIDED_NOGPS"

    @property
    def safe_mode_name(self) -> str:
        return self.safe_mode or SAFE_MODES[self.flavour][0]

    def control_request(self) -> ModeRequest:
        return _REQUEST[self.control_mode]

    def safe_request(self) -> ModeRequest:
        return _REQUEST[self.safe_mode_name]

    def mode_name(self, custom_mode: int) -> str:
        if self.flavour is Flavour.PX4:
            main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
            return _PX4_MODES.get((main, sub), f"PX4_{main}_{sub}")
        return _APM_MODES.get(int(custom_mode), f"MODE_{custom_mode}")

    def mode_kind(self, name: str) -> ModeKind:
        if name == self.control_mode:
            return ModeKind.CONTROL
        if name == self.safe_mode_name:
            return ModeKind.SAFE
        if name in HOLD_MODES[self.flavour]:
            return ModeKind.HOLD
        return ModeKind.OTHER

    def request(self, name: str) -> ModeRequest:
        """The DO_SET_MODE of a mode name (control or one of SAFE_MODES)."""
        return _REQUEST[name]

    @property
    def hold_modes_text(self) -> str:
        """The modes an engage starts from, for messages."""
        return ", ".join((*HOLD_MODES[self.flavour], self.safe_mode_name)
                         if self.safe_mode_name not in HOLD_MODES[self.flavour]
                         else HOLD_MODES[self.flavour])

    def heartbeat(self, base_mode: int, custom_mode: int) -> HeartbeatView:
        name = self.mode_name(int(custom_mode))
        return HeartbeatView(name, self.mode_kind(name),
                             bool(int(base_mode) & MAV_MODE_FLAG_SAFETY_ARMED))

    # --- parameters ------------------------------------------------------------
    @property
    def hover_param(self) -> str:
        return "MPC_THR_HOVER" if self.flavour is Flavour.PX4 else "MOT_THST_HOVER"

    def required_params(self) -> tuple[tuple[str, float], ...]:
        """Parameters the daemon sets (and verifies) before engaging."""
        if self.flavour is Flavour.ARDUPILOT:
            return (("GUID_OPTIONS", float(GUID_OPTIONS_THRUST_IS_THRUST)),
                    ("GUID_TIMEOUT", GUID_TIMEOUT_S))
        return (("COM_OBL_RC_ACT", float(COM_OBL_RC_ACT_HOLD)),)

    def param_wire(self, name: str, value: float) -> tuple[float, int]:
        """(PARAM_SET.param_value, param_type) of a required parameter: PX4 sends its
        integers bytewise in the float's bytes (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_
        BYTEWISE), ArduPilot casts."""
        if name == "GUID_TIMEOUT":
            return float(value), MAV_PARAM_TYPE_REAL32
        if self.flavour is Flavour.PX4:
            raw = struct.pack("<i", round(value))
            return float(struct.unpack("<f", raw)[0]), MAV_PARAM_TYPE_INT32
        return float(value), MAV_PARAM_TYPE_INT32

    @staticmethod
    def param_ok(name: str, wanted: float, echoed: float) -> bool:
        if name == "GUID_OPTIONS":
            return round(echoed) & GUID_OPTIONS_THRUST_IS_THRUST != 0
        return abs(echoed - wanted) <= 1e-6 * max(1.0, abs(wanted))

    # --- streams ---------------------------------------------------------------
    def streams(self, attitude_rate_hz: float) -> tuple[StreamRequest, ...]:
        """Telemetry the daemon asks for: attitude at the control-grade rate, the
        applied thrust (hover measurement) and the estimator's vertical speed (the sink
        monitor, companion.daemon.sink). Frame times come from the camera stream."""
        # ATTITUDE carries the gyro rates too (rollspeed...), so it is the IMU stream
        # the law needs; HIGHRES_IMU at 100 Hz would double the traffic for nothing.
        return (
            StreamRequest("ATTITUDE", MSG_ATTITUDE, attitude_rate_hz),
            StreamRequest("ATTITUDE_TARGET", MSG_ATTITUDE_TARGET, 20.0),
            StreamRequest("VFR_HUD", MSG_VFR_HUD, SINK_SAMPLE_HZ),
        )

    def optional_streams(self) -> tuple[StreamRequest, ...]:
        """Telemetry that chooses the safe mode (companion.link.safemode): a position
        estimate (LOCAL_POSITION_NED; ArduPilot's EKF_STATUS_REPORT) and the throttle
        stick (RC_CHANNELS). Requested only while it does not arrive, so that a rate
        another controller on the same link asked for is never lowered."""
        extra = (StreamRequest("RC_CHANNELS", MSG_RC_CHANNELS, 2.0),
                 StreamRequest("LOCAL_POSITION_NED", MSG_LOCAL_POSITION_NED, 2.0))
        if self.flavour is Flavour.ARDUPILOT:
            extra += (StreamRequest("EKF_STATUS_REPORT", MSG_EKF_STATUS_REPORT, 2.0),)
        return extra

    @property
    def needs_data_stream_request(self) -> bool:
        """ArduPilot sends nothing until REQUEST_DATA_STREAM / SET_MESSAGE_INTERVAL."""
        return self.flavour is Flavour.ARDUPILOT


def interval_us(rate_hz: float) -> int:
    """SET_MESSAGE_INTERVAL's param2 for a rate (-1 disables)."""
    if rate_hz <= 0.0:
        return -1
    return round(1e6 / rate_hz)


@dataclass(frozen=True)
class ThrustMap:
    """Newtons -> normalised throttle through the hover throttle: ``throttle =
    h * T / T_hover`` (a linear thrust curve through the measured hover point), clipped to
    ``[throttle_min, throttle_max]``. The law's remaining scale error is the observer's."""

    hover_throttle: float
    hover_thrust_N: float
    throttle_min: float = 0.05
    throttle_max: float = 0.95

    def __post_init__(self) -> None:
        if not HOVER_THROTTLE_MIN <= self.hover_throttle <= HOVER_THROTTLE_MAX:
            raise ValueError(f"hover throttle {self.hover_throttle} is outside "
                             f"[{HOVER_THROTTLE_MIN}, {HOVER_THROTTLE_MAX}]")
        if not self.hover_thrust_N > 0.0:
            raise ValueError("hover_thrust_N must be > 0")
        if not 0.0 <= self.throttle_min < self.hover_throttle < self.throttle_max <= 1.0:
            raise ValueError("need 0 <= throttle_min < hover throttle < throttle_max <= 1")

    def throttle(self, thrust_N: float) -> float:
        """One thrust (a non-finite one is refused), or an array (simulated batches:
        non-finite entries stay non-finite)."""
        if np.ndim(thrust_N) == 0 and not math.isfinite(thrust_N):
            raise ValueError(f"thrust {thrust_N} N is not finite")
        x = np.clip(self.hover_throttle * np.asarray(thrust_N, dtype=float)
                    / self.hover_thrust_N, self.throttle_min, self.throttle_max)
        return float(x) if x.ndim == 0 else x  # type: ignore[return-value]

    def thrust_N(self, throttle: float) -> float:
        return throttle * self.hover_thrust_N / self.hover_throttle
