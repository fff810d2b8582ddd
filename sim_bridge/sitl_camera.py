"""``sim-bridge sitl-camera``: the product's synthetic camera on a real SITL (edge).

It reads the SITL's ground truth (ArduPilot ``SIM_STATE``, PX4 ``HIL_STATE_QUATERNION``,
both requested with SET_MESSAGE_INTERVAL; :mod:`sim_bridge.sitl_truth`), renders the
emulator's camera (the same :class:`sim_bridge.serve_camera.CameraProcess`, calibration,
mount and target as ``sim-bridge serve`` with the same scenario YAML) at the filtered true
pose, and serves MJPEG whose ``X-Timestamp-Us`` (or ``camera.timestamp_header``) is the
capture time in the **autopilot's** clock: frames are captured on the 1 / camera_rate_hz
grid of autopilot time, as the emulator captures them.

Autopilot time comes from a :class:`companion.link.clock.ClockMap` fed by the link's
``ATTITUDE.time_boot_ms``; the truth messages carry no usable stamp (ArduPilot's has
none, PX4 leaves ``time_usec`` 0), so each is stamped with the clock at its arrival.

:class:`SitlCamera` is the loop body without a socket (``feed`` messages, ``tick`` at
local times): ``sim-bridge sitl-fly`` runs it on its own link, ``run_sitl_camera`` on a
link of its own.
"""

from __future__ import annotations

import csv
import json
import math
import signal
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from companion.configtools import parse_triple
from companion.frames import R_to_quat_wxyz
from companion.link.clock import ClockMap
from sim_bridge.emulator import FrameJob
from sim_bridge.emulator_config import CameraConfig
from sim_bridge.sitl_truth import (
    DEFAULT_TAU_S,
    EARTH_RADIUS_M,
    TRUTH_MSG_ID,
    FilterParams,
    Pose,
    Scene,
    TruthError,
    default_origin_W_m,
    filter_step,
    interpolate,
    sample_from_message,
)
from sim_bridge.world_config import WorldConfig

READY = "sim-bridge sitl-camera READY "
TRUTH_STALE_S = 0.5  # autopilot seconds without a truth sample: no frames
#: autopilot seconds of fixes the pose filter averages after a (re)start before frames
#: are rendered from it (sitl_truth.filter_step: a quantised fix alone is up to 1.1 cm
#: off, 0.7 px at 4.5 m)
SETTLE_S = 0.5
#: local seconds: an ATTITUDE this close to a truth sample is its twin. Both autopilots
#: send the two in the same loop iteration when both are due (requested at one rate), so
#: the ATTITUDE's time_boot_ms stamps the truth exactly, whatever the transport delay
PAIR_WINDOW_S = 0.003
MAV_COMP_ID_CAMERA = 100


@dataclass(frozen=True)
class BridgeOptions:
    autopilot: str  # ardupilot | px4
    origin: tuple[float, float, float] | None = None  # lat, lon, alt of the SITL origin
    origin_W_m: tuple[float, float, float] | None = None  # None: below the config's start
    truth_rate_hz: float = 100.0
    tau_s: float | None = None  # None: the autopilot's default (sitl_truth.DEFAULT_TAU_S)

    def __post_init__(self) -> None:
        if self.autopilot not in TRUTH_MSG_ID:
            raise ValueError(f"--autopilot {self.autopilot!r}: ardupilot or px4")
        if not 1.0 <= self.truth_rate_hz <= 400.0:
            raise ValueError(f"--truth-rate {self.truth_rate_hz} not in [1, 400] Hz")
        if self.origin is not None:
            lat, lon, alt = self.origin
            if not (-90 <= lat <= 90 and -180 <= lon <= 180 and math.isfinite(alt)):
                raise ValueError(f"--origin {self.origin}: lat, lon in degrees, alt in m")


class SitlCamera:
    """The bridge's state: clock, scene, pose filter, the camera process and its grid."""

    def __init__(self, world: WorldConfig, cam: CameraConfig, opts: BridgeOptions,
                 frames_log: str = "", start_camera: bool = True) -> None:
        self.world, self.cam_cfg, self.opts = world, cam, opts
        self.clock = ClockMap()
        self.scene: Scene | None = None
        if opts.origin is not None:
            self.scene = self._scene(*opts.origin)
        tau = opts.tau_s if opts.tau_s is not None else DEFAULT_TAU_S[opts.autopilot]
        self.fparams = FilterParams(tau_s=tau)
        self.pose: Pose | None = None
        self.prev_pose: Pose | None = None
        self.armed: bool | None = None
        self.period_s = 1.0 / world.sensing.camera_rate_hz
        self.max_wait_s = 2.5 / opts.truth_rate_hz
        self.next_k: int | None = None
        self.seq = 0
        self.samples = 0
        self.paired = 0  # samples stamped by their ATTITUDE twin
        self._att: tuple[float, float] | None = None  # newest ATTITUDE (local, boot)
        self._pending: tuple[Any, float] | None = None  # a truth sample awaiting its twin
        self.bad_samples = 0
        self.skipped = 0
        self.camera: Any = None
        self.url = ""
        if start_camera:
            from sim_bridge.serve_camera import CameraProcess, CameraSpec

            self.camera = CameraProcess(CameraSpec.of(cam, world.target))
            self.url = self.camera.url
        self._log_fh = (open(frames_log, "w", newline="", encoding="utf-8")  # noqa: SIM115
                        if frames_log else None)  # closed in close()
        self._log = csv.writer(self._log_fh) if self._log_fh else None
        if self._log:
            self._log.writerow(("seq", "t_capture_s", "x_m", "y_m", "z_m", "qw", "qx", "qy",
                                "qz", "submitted"))

    def _scene(self, lat: float, lon: float, alt: float) -> Scene:
        o = self.opts.origin_W_m or default_origin_W_m(self.world.initial.p_W_m)
        return Scene(lat, lon, alt, o, EARTH_RADIUS_M[self.opts.autopilot])

    # --- input ---------------------------------------------------------------------
    def feed(self, msg: Any, local_s: float) -> None:
        """One message from the autopilot, received at local monotonic ``local_s``."""
        kind = msg.get_type()
        if kind == "ATTITUDE":
            self.clock, ok = self.clock.add_checked(local_s, msg.time_boot_ms * 1e-3)
            if not ok:
                return
            pend = self._pending
            if pend is not None and 0.0 <= local_s - pend[1] <= PAIR_WINDOW_S:
                self._pending = None  # the truth sample came first: this is its twin
                self.paired += 1
                self._truth(pend[0], msg.time_boot_ms * 1e-3)
                return
            self.flush(local_s)
            self._att = (local_s, msg.time_boot_ms * 1e-3)
        elif kind == "HEARTBEAT":
            if msg.autopilot != 8:  # MAV_AUTOPILOT_INVALID: not the autopilot
                self.armed = bool(msg.base_mode & 128)
        elif kind in ("SIM_STATE", "HIL_STATE_QUATERNION") and self.clock.synced:
            self.flush(local_s)
            a = self._att
            if a is not None and 0.0 <= local_s - a[0] <= PAIR_WINDOW_S:
                self._att = None  # its twin came first
                self.paired += 1
                self._truth(msg, a[1])
            else:  # wait a moment for the twin (flush: the clock at arrival)
                self._pending = (msg, local_s)

    def flush(self, local_s: float) -> None:
        """A truth sample whose ATTITUDE twin did not come within ``PAIR_WINDOW_S``:
        stamped with the clock map at its arrival (late by the transport delay)."""
        pend = self._pending
        if pend is not None and (local_s - pend[1] > PAIR_WINDOW_S or local_s < pend[1]):
            self._pending = None
            self._truth(pend[0], self.clock.boot_at(pend[1]))

    def _truth(self, msg: Any, t_boot_s: float) -> None:
        sc = self.scene
        try:
            s = sample_from_message(msg, t_boot_s, None if sc is None
                                    else (sc.lat0_deg, sc.lon0_deg, sc.alt0_m))
        except TruthError:
            self.bad_samples += 1
            return
        if s is None:
            return
        if self.scene is None:
            if self.armed is not False:  # unknown yet, or armed: no ground fix
                return
            self.scene = self._scene(s.lat_deg, s.lon_deg, s.alt_m)
        new = filter_step(self.pose, s, self.scene, self.fparams)
        self.prev_pose = None if new.restarts != getattr(self.pose, "restarts", 0) \
            else self.pose
        self.pose = new
        self.samples += 1

    @property
    def origin_known(self) -> bool:
        return self.scene is not None

    @property
    def settled(self) -> bool:
        """The pose filter has averaged ``SETTLE_S`` of fixes since its (re)start."""
        p = self.pose
        return p is not None and (p.fixes is None or p.fixes >= SETTLE_S * self.opts.truth_rate_hz)

    def truth_at(self, t_boot_s: float) -> Pose | None:
        """The filtered true pose at an autopilot time: interpolated between the two
        newest samples, extrapolated beyond them (None when stale)."""
        p = self.pose
        if p is None or abs(t_boot_s - p.t_boot_s) > TRUTH_STALE_S:
            return None
        if self.prev_pose is not None:
            return interpolate(self.prev_pose, p, t_boot_s)
        return p.at(t_boot_s)

    # --- frames --------------------------------------------------------------------
    def tick(self, local_s: float) -> int:
        """Submit the frames due by ``local_s``; returns how many were captured. A frame
        waits for the first truth sample after its capture time (interpolated, not
        extrapolated: the attitude changes too fast between 50 Hz samples), unless that
        is more than ``max_wait_s`` late (then it is extrapolated)."""
        self.flush(local_s)
        if not self.clock.synced or self.pose is None or not self.settled:
            return 0
        now = self.clock.boot_at(local_s)
        k_now = math.floor(now / self.period_s + 1e-9)
        if self.next_k is None or k_now - self.next_k > 3:  # first frame, or far behind
            self.next_k = k_now
        n = 0
        while self.next_k <= k_now and (self.next_k * self.period_s <= self.pose.t_boot_s
                                        or now - self.next_k * self.period_s > self.max_wait_s):
            t_cap = self.next_k * self.period_s
            self.next_k += 1
            pose = self.truth_at(t_cap)
            if pose is None:
                continue
            self._capture(t_cap, pose)
            n += 1
        return n

    def _capture(self, t_cap: float, pose: Pose) -> None:
        job = FrameJob(self.seq, t_cap, t_cap, tuple(pose.p_W_m.tolist()),  # type: ignore[arg-type]
                       tuple(pose.R_WB.ravel().tolist()),
                       tuple(pose.v_W_m_s.tolist()),  # type: ignore[arg-type]
                       tuple(pose.omega_B_rad_s.tolist()),  # type: ignore[arg-type]
                       False, False, frozenset(), False)
        ok = self.camera.submit(job) if self.camera is not None else True
        if not ok:
            self.skipped += 1
        if self._log:
            q = R_to_quat_wxyz(pose.R_WB)
            self._log.writerow((self.seq, f"{t_cap:.6f}", *(f"{x:.6f}" for x in pose.p_W_m),
                                *(f"{x:.7f}" for x in q), int(ok)))
        self.seq += 1

    def status(self) -> dict[str, Any]:
        sc = self.scene
        return {"camera": self.url, "autopilot": self.opts.autopilot,
                "origin": None if sc is None else [sc.lat0_deg, sc.lon0_deg, sc.alt0_m],
                "origin_W_m": None if sc is None else list(sc.origin_W_m),
                "frames": self.seq, "skipped": self.skipped, "truth_samples": self.samples,
                "truth_paired": self.paired,
                "bad_truth_samples": self.bad_samples, "filter_restarts":
                    0 if self.pose is None else self.pose.restarts}

    def close(self) -> None:
        if self.camera is not None:
            self.camera.stop()
            self.camera = None
        if self._log_fh:
            self._log_fh.close()
            self._log_fh = None


def request_truth(link: Any, autopilot: str, target_system: int, rate_hz: float) -> None:
    """SET_MESSAGE_INTERVAL for ATTITUDE (the clock) and the ground-truth message at the
    same rate, so that each truth sample comes with an ATTITUDE twin (``SitlCamera.feed``)."""
    for mid, hz in ((30, rate_hz), (TRUTH_MSG_ID[autopilot], rate_hz)):
        link.mav.command_long_send(target_system, 1, 511, 0, mid, 1e6 / hz, 0, 0, 0, 0, 0)


def wait_autopilot(link: Any, timeout_s: float) -> Any:
    """The first autopilot HEARTBEAT (not a GCS / companion), or raise."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        m = link.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        if m is not None and m.autopilot != 8 and m.get_srcComponent() == 1:
            return m
    raise RuntimeError(f"no autopilot heartbeat within {timeout_s:g} s")


def run_sitl_camera(world: WorldConfig, cam: CameraConfig, opts: BridgeOptions, url: str,
                    duration_s: float | None = None, frames_log: str = "",
                    connect_timeout_s: float = 30.0) -> int:
    """The standalone bridge on its own MAVLink link; stops on SIGTERM / Ctrl-C."""
    import os

    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    link = mavutil.mavlink_connection(url, source_system=255, source_component=MAV_COMP_ID_CAMERA,
                                      dialect="ardupilotmega", autoreconnect=True)
    stop = {"flag": False}

    def on_signal(*_: object) -> None:
        stop["flag"] = True

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    bridge: SitlCamera | None = None
    try:
        hb = wait_autopilot(link, connect_timeout_s)
        sysid = hb.get_srcSystem()
        bridge = SitlCamera(world, cam, opts, frames_log)
        bridge.feed(hb, time.monotonic())
        request_truth(link, opts.autopilot, sysid, opts.truth_rate_hz)
        t_start = time.monotonic()
        next_hb = next_req = 0.0
        announced = False
        while not stop["flag"]:
            now = time.monotonic()
            if duration_s is not None and now - t_start >= duration_s:
                break
            if now >= next_hb:
                link.mav.heartbeat_send(18, 8, 0, 0, 4)  # ONBOARD_CONTROLLER, INVALID
                next_hb = now + 1.0
            if now >= next_req and (bridge.pose is None
                                    or not bridge.clock.synced
                                    or bridge.clock.boot_at(now) - bridge.pose.t_boot_s > 1.0):
                request_truth(link, opts.autopilot, sysid, opts.truth_rate_hz)
                next_req = now + 2.0
            m = link.recv_match(blocking=True, timeout=0.005)
            while m is not None:
                if m.get_srcSystem() == sysid and m.get_srcComponent() == 1:
                    bridge.feed(m, time.monotonic())
                m = link.recv_match(blocking=False)
            bridge.tick(time.monotonic())
            if not announced and bridge.origin_known and bridge.settled:
                print(READY + json.dumps(bridge.status()), flush=True)
                announced = True
            if not announced and bridge.armed and opts.origin is None \
                    and now - t_start > 5.0:
                raise RuntimeError("the vehicle is armed, so its fix is no ground origin: "
                                   "pass --origin LAT,LON,ALT (the SITL's home)")
        return 0
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        if bridge is not None:
            print("sim-bridge sitl-camera STATUS " + json.dumps(bridge.status()), flush=True)
            bridge.close()
        link.close()


def add_parser(sub: Any) -> None:
    s = sub.add_parser("sitl-camera", help="synthetic MJPEG camera from a real SITL's "
                       "ground truth (SIM_STATE / HIL_STATE_QUATERNION)")
    s.add_argument("config", nargs="?", default=None,
                   help="emulator scenario YAML (world + camera), as for `sim-bridge serve`")
    s.add_argument("--autopilot", choices=["ardupilot", "px4"], required=True)
    s.add_argument("--mavlink", required=True, metavar="URL",
                   help="a link of its own to the SITL, e.g. tcp:127.0.0.1:5762 (ArduPilot "
                        "SERIAL1) or udpin:0.0.0.0:14550 (PX4 GCS link)")
    s.add_argument("--origin", default=None, metavar="LAT,LON,ALT",
                   help="the SITL's origin (home); default: the fix while disarmed")
    s.add_argument("--scene-origin", default=None, metavar="N,E,D",
                   help="where the SITL origin sits in the config's world frame "
                        "(default: below the config's start position, on the ground)")
    s.add_argument("--truth-rate", type=float, default=100.0, help="Hz (default 100)")
    s.add_argument("--filter-tau", type=float, default=None,
                   help="pose filter time constant [s] (default ardupilot 2, px4 0.5)")
    s.add_argument("--mjpeg-port", type=int, default=None, help="default: the config's")
    s.add_argument("--timestamp-header", default=None,
                   help="capture-time header name (default: the config's, X-Timestamp-Us)")
    s.add_argument("--frames-log", default="", metavar="FILE",
                   help="CSV per frame: seq, capture time, the pose rendered")
    s.add_argument("--duration", type=float, default=None, help="stop after S wall seconds")


def run(args: Any) -> int:
    from sim_bridge.emulator_config import load_emulator
    from sim_bridge.world_config import load_world

    cfg, doc = load_emulator(args.config, args.autopilot)
    world = load_world(doc, source=cfg.source)
    cam = cfg.camera
    if args.mjpeg_port is not None:
        cam = replace(cam, mjpeg_port=int(args.mjpeg_port))
    if args.timestamp_header:
        cam = replace(cam, timestamp_header=args.timestamp_header)
    opts = BridgeOptions(
        args.autopilot, parse_triple(args.origin, "--origin") if args.origin else None,
        parse_triple(args.scene_origin, "--scene-origin") if args.scene_origin else None,
        float(args.truth_rate), args.filter_tau)
    try:
        return run_sitl_camera(world, cam, opts, args.mavlink, args.duration,
                               str(Path(args.frames_log).resolve()) if args.frames_log else "")
    except RuntimeError as exc:
        print(f"sim-bridge sitl-camera: error: {exc}", file=sys.stderr)
        return 3
