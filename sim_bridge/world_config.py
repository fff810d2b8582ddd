"""The world part of a scenario YAML -> frozen dataclasses, validated once at load.

Only the sections ``vehicle``, ``target``, ``initial``, ``sensing`` and ``wind`` are read
here (the names in :data:`SECTIONS`); any other top-level key (``controller:``,
``camera:`` ...) belongs to another loader and is ignored. Inside a section unknown keys,
wrong types and out-of-range values are refused with a :class:`WorldConfigError` naming
file, key and reason. Every default lives in exactly one place: the dataclass field.

The paper's scenario (section 4) as YAML::

    vehicle:
      mass_kg: 5.0
      inertia_kg_m2: [0.1, 0.1, 0.18]   # not given in the paper; a typical 5 kg quad
    target:
      marks_W_m: [[0, 0.5, -3.5], [0, -0.5, -3.5], [0, -0.5, -2.5], [0, 0.5, -2.5]]
      normal_W: [1, 0, 0]          # from the camera towards the target (x = 0 plane)
    initial:
      p_W_m: [-4.5, -2, -4]
      euler_deg: [0, 0, 0]
      v_W_m_s: [0, 0, 0]

``load_world(that)`` gives ``vehicle.rate_loop == "ideal"`` (omega = setpoint, as in
the paper), calm wind and noise-free sensing.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.configtools import ConfigError, build, load_yaml
from companion.frames import euler_to_R_WB
from sim_bridge.plant import VehicleParams
from sim_bridge.wind import WindParams

SECTIONS = ("vehicle", "target", "initial", "sensing", "wind")
#: marks farther than this from their best-fit plane are refused [m]
COPLANAR_TOL_M = 1e-6
#: the given normal must be this parallel to the fitted plane normal (|cos| >= 1 - tol)
NORMAL_TOL = 1e-6


#: A scenario's world sections are malformed (the message names file, key and reason).
WorldConfigError = ConfigError


def _arr(name: str, v: object, shape: tuple[int, ...] | None = None) -> NDArray[np.float64]:
    a = np.array(v, dtype=float)
    if shape is not None and a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite")
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class TargetGeometry:
    """``N >= 3`` coplanar marks (NED, m) and the unit plane normal ``normal_W`` pointing
    from the camera side towards the target (the paper's eta)."""

    marks_W_m: NDArray[np.float64]
    normal_W: NDArray[np.float64]

    def __post_init__(self) -> None:
        P = np.array(self.marks_W_m, dtype=float)
        if P.ndim != 2 or P.shape[1] != 3:
            raise ValueError(f"marks_W_m must be a list of [x, y, z] points, got shape {P.shape}")
        if P.shape[0] < 3:
            raise ValueError(f"marks_W_m needs at least 3 marks, got {P.shape[0]}")
        P = _arr("marks_W_m", P)
        n = _arr("normal_W", self.normal_W, (3,)).copy()
        nn = float(np.linalg.norm(n))
        if nn < 1e-9:
            raise ValueError("normal_W must be non-zero")
        n /= nn
        c = P - P.mean(axis=0)
        _, s, Vt = np.linalg.svd(c)
        if s[1] < 1e-6 * max(1.0, s[0]):
            raise ValueError("marks_W_m are collinear (or coincident): no target plane")
        fit_n = Vt[2]
        dist = float(np.max(np.abs(c @ fit_n)))
        if dist > COPLANAR_TOL_M:
            raise ValueError(f"marks_W_m are not coplanar: a mark is {dist:.3g} m off their "
                             f"best-fit plane (tolerance {COPLANAR_TOL_M} m)")
        cosang = abs(float(fit_n @ n))
        if cosang < 1.0 - NORMAL_TOL:
            raise ValueError(f"normal_W {n.round(6).tolist()} is not perpendicular to the "
                             f"marks' plane (plane normal +-{fit_n.round(6).tolist()})")
        n.setflags(write=False)
        object.__setattr__(self, "marks_W_m", P)
        object.__setattr__(self, "normal_W", n)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, TargetGeometry):
            return NotImplemented
        return bool(np.array_equal(self.marks_W_m, other.marks_W_m)
                    and np.array_equal(self.normal_W, other.normal_W))

    __hash__ = None  # type: ignore[assignment]

    @property
    def centroid_W_m(self) -> NDArray[np.float64]:
        return self.marks_W_m.mean(axis=0)


@dataclass(frozen=True)
class InitialState:
    """Initial position (NED, m), ZYX Euler attitude (roll, pitch, yaw in degrees) and
    world velocity."""

    p_W_m: tuple[float, float, float]
    euler_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    v_W_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("p_W_m", "euler_deg", "v_W_m_s"):
            object.__setattr__(self, name, tuple(_arr(name, getattr(self, name), (3,)).tolist()))
        if abs(self.euler_deg[1]) >= 90.0:
            raise ValueError(f"euler_deg pitch must be in (-90, 90), got {self.euler_deg[1]}")

    @property
    def R_WB(self) -> NDArray[np.float64]:
        r, p, y = np.radians(self.euler_deg)
        return euler_to_R_WB(float(r), float(p), float(y))


@dataclass(frozen=True)
class SensingParams:
    """Sensor timing and error model (defaults: perfect sensors)."""

    camera_rate_hz: float = 30.0
    camera_latency_s: float = 0.0
    # each frame's latency is camera_latency_s + U(0, camera_latency_jitter_s); frames stay
    # in capture order (a late frame holds back the ones behind it, as a stream does)
    camera_latency_jitter_s: float = 0.0
    frame_drop_prob: float = 0.0  # each captured frame is lost with this probability
    feature_noise_rad: float = 0.0  # std of bearing-direction noise per mark
    gyro_noise_rad_s: float = 0.0  # white-noise std per sample
    gyro_bias_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    attitude_bias_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)  # roll, pitch, yaw
    # a slowly wandering attitude-estimate error on top of the bias (roll, pitch, yaw):
    # per axis a first-order Gauss-Markov process of this std and correlation time (PX4
    # 1.15 SIH's EKF: roll / pitch error std 0.77 / 0.45 deg, docs/sitl.md)
    attitude_error_std_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    attitude_error_tau_s: float = 10.0
    # a slowly wandering error of the autopilot's body-rate estimate (roll, pitch, yaw),
    # which its rate loop flies by: reported = true + e, flown = commanded - e; per axis a
    # first-order Gauss-Markov process (PX4 1.15 SIH: the std of 1 s means of true -
    # ATTITUDE's rate 0.011 / 0.005 / 0.003 rad/s, docs/sitl.md)
    rate_error_std_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rate_error_tau_s: float = 5.0
    # white noise (std) on the autopilot's vertical speed (VFR_HUD.climb) per sample
    climb_noise_m_s: float = 0.0
    physics_rate_hz: float = 1000.0

    def __post_init__(self) -> None:
        for name, lo, hi in (("camera_rate_hz", 0.0, 1000.0), ("camera_latency_s", 0.0, 1.0),
                             ("camera_latency_jitter_s", 0.0, 1.0),
                             ("frame_drop_prob", 0.0, 0.9),
                             ("feature_noise_rad", 0.0, 0.1), ("gyro_noise_rad_s", 0.0, 1.0),
                             ("climb_noise_m_s", 0.0, 1.0),
                             ("attitude_error_tau_s", 0.01, 1e4),
                             ("rate_error_tau_s", 0.01, 1e4),
                             ("physics_rate_hz", 200.0, 100000.0)):
            x = float(getattr(self, name))
            if not (math.isfinite(x) and lo <= x <= hi):
                raise ValueError(f"{name} must be in [{lo}, {hi}], got {x}")
            object.__setattr__(self, name, x)
        if self.camera_rate_hz <= 0.0:
            raise ValueError(f"camera_rate_hz must be > 0, got {self.camera_rate_hz}")
        if self.camera_rate_hz > self.physics_rate_hz:
            raise ValueError(f"camera_rate_hz ({self.camera_rate_hz}) must not exceed "
                             f"physics_rate_hz ({self.physics_rate_hz})")
        for name in ("gyro_bias_rad_s", "attitude_bias_deg", "attitude_error_std_deg",
                     "rate_error_std_rad_s"):
            object.__setattr__(self, name, tuple(_arr(name, getattr(self, name), (3,)).tolist()))
        if max(abs(x) for x in self.gyro_bias_rad_s) > 1.0:
            raise ValueError(f"gyro_bias_rad_s must be within +-1 rad/s, got "
                             f"{self.gyro_bias_rad_s}")
        if not all(0.0 <= x <= 0.5 for x in self.rate_error_std_rad_s):
            raise ValueError(f"rate_error_std_rad_s must be within 0..0.5 rad/s, got "
                             f"{self.rate_error_std_rad_s}")
        if not all(0.0 <= x <= 10.0 for x in self.attitude_error_std_deg):
            raise ValueError(f"attitude_error_std_deg must be within 0..10 deg, got "
                             f"{self.attitude_error_std_deg}")
        if max(abs(x) for x in self.attitude_bias_deg) > 45.0:
            raise ValueError(f"attitude_bias_deg must be within +-45 deg, got "
                             f"{self.attitude_bias_deg}")

    @property
    def physics_dt_s(self) -> float:
        return 1.0 / self.physics_rate_hz


@dataclass(frozen=True)
class WorldConfig:
    """Everything about the simulated world of one scenario."""

    vehicle: VehicleParams
    target: TargetGeometry
    initial: InitialState
    sensing: SensingParams
    wind: WindParams
    source: str = "<dict>"


WORLD_SECTIONS: dict[str, type] = {"vehicle": VehicleParams, "target": TargetGeometry,
                                   "initial": InitialState, "sensing": SensingParams,
                                   "wind": WindParams}


def load_world(path_or_dict: str | os.PathLike[str] | dict[str, Any], *,
               source: str = "<dict>") -> WorldConfig:
    """Load and validate the world sections of a scenario (YAML path or parsed dict;
    ``source`` names a dict's file in error messages)."""
    if isinstance(path_or_dict, dict):
        src, doc = source, path_or_dict
    else:
        src = os.fspath(path_or_dict)
        doc = load_yaml(src)
    for sec in ("vehicle", "target", "initial"):
        if sec not in doc:
            raise ConfigError(src, sec, "required section missing")
    parts = {sec: build(cls, doc.get(sec), src, sec) for sec, cls in WORLD_SECTIONS.items()}
    world = WorldConfig(source=src, **parts)  # type: ignore[arg-type]
    cross_check(world, src)
    return world


def cross_check(w: WorldConfig, src: str) -> None:
    """Checks that need two sections."""
    rel = w.target.marks_W_m - np.array(w.initial.p_W_m)
    depth = rel @ w.target.normal_W
    if np.any(depth <= 0.0):
        raise ConfigError(
            src, "target.normal_W", "must point from the camera towards the target, but "
            f"initial.p_W_m is {float(-depth.min()):.3g} m on the wrong side of the plane")
    if w.vehicle.rate_loop == "first_order" and w.sensing.physics_dt_s > 2.5 * \
            w.vehicle.rate_tau_s:
        raise ConfigError(src, "sensing.physics_rate_hz",
                          f"too low for vehicle.rate_tau_s={w.vehicle.rate_tau_s}")
    if w.vehicle.motor_tau_s > 0.0 and w.sensing.physics_dt_s > 2.5 * w.vehicle.motor_tau_s:
        raise ConfigError(src, "sensing.physics_rate_hz",
                          f"too low for vehicle.motor_tau_s={w.vehicle.motor_tau_s}")
