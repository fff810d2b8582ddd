"""``sim-bridge sitl-fly``: the daemon on a real SITL, end to end (edge: processes, MAVLink).

1. Connects on a link of its own, requests the ground truth and runs the SITL camera
   bridge in-process (:class:`sim_bridge.sitl_camera.SitlCamera`), its origin the
   vehicle's fix on the ground.
2. Arms, takes off and flies to the scenario's start pose with position setpoints
   (PX4: OFFBOARD ``SET_POSITION_TARGET_LOCAL_NED``; ArduPilot: GUIDED), corrected by
   the truth (setpoint = estimate + truth error, so the autopilot's estimator offsets do
   not move the start), and holds it for ``--settle`` s.
3. Hands over as ``docs/daemon.md`` documents: the vehicle in the safe mode that holds it
   (PX4 Hold, ArduPilot BRAKE) and ``companion run CONFIG --engage --duration S`` as a
   separate process on its own link; or (``--handover takeover``) sitl-fly holds it in
   the control mode itself, as another controller (PX4 OFFBOARD position setpoints,
   ArduPilot GUIDED_NOGPS attitude + thrust, :mod:`sim_bridge.sitl_hold`), and the
   daemon runs with ``--engage --takeover`` (:mod:`sim_bridge.sitl_daemon`).
4. Records the truth (``truth.csv``, the emulator's columns) while the daemon flies.
5. After the daemon's duration (it hands back to its safe mode and exits), or on any
   failure, takes the vehicle back into the mode that holds altitude and lands it, then
   disarms. Every failure path goes through ``_safe``: Hold / BRAKE first, then land.

Writes ``metrics.json`` as ``sim-bridge loopback`` (errors by SITL truth) plus the
setpoint rate, latency and engage time from the daemon's tlog.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from companion.configtools import parse_triple
from companion.frames import R_to_quat_wxyz, R_WB_to_euler, euler_to_R_WB
from sim_bridge.sitl_camera import (
    MAV_COMP_ID_CAMERA,
    BridgeOptions,
    SitlCamera,
    request_truth,
)
from sim_bridge.sitl_daemon import (
    CONTROL,
    DEFAULT_LINKS,
    SAFE,
    FlightError,
    check_refusal,
    daemon_config,
    nogps_hold,
    run_daemon,
    truth_err,
)
from sim_bridge.sitl_hold import attitude_hold
from sim_bridge.sitl_metrics import sitl_metrics, write_truth

#: per autopilot: (name, base/custom mode) of what sitl-fly commands
PX4_MODES = {"HOLD": (4, 3), "OFFBOARD": (6, 0), "LAND": (4, 6)}
AP_MODES = {"GUIDED": 4, "BRAKE": 17, "LAND": 9, "ALT_HOLD": 2, "LOITER": 5, "GUIDED_NOGPS": 20}
AP_NAMES = {v: k for k, v in AP_MODES.items()}
PX4_NAMES = {(2, 0): "ALTCTL", (3, 0): "POSCTL", (4, 3): "HOLD", (4, 6): "LAND",
             (4, 2): "TAKEOFF", (4, 5): "RTL", (6, 0): "OFFBOARD", (7, 0): "STABILIZED",
             (1, 0): "MANUAL"}
OURS = ("OFFBOARD", "GUIDED", "GUIDED_NOGPS")  # modes loopback's metrics count as commanded
START_TOL_M = 0.15  # the start pose by truth
START_MAX_M = 1.0  # beyond this after the wait: abort
# the hand-over waits (at most STEADY_WAIT_S) for the vehicle within START_TOL_M of the
# start and slower than this, by truth: PX4's position hold wanders by 0.1-0.5 m and at
# up to 0.3 m/s (SIH's estimator), which at the scenario's start (its outer mark 29 deg
# off the axis, the image's edge at 32.6) rolled the target out of view on engage
STEADY_MAX_M_S = 0.1
STEADY_WAIT_S = 30.0


#: how the vehicle is held when the daemon is started with --engage:
#: safe: the safe mode (PX4 Hold, ArduPilot BRAKE), as docs/daemon.md documents today;
#: takeover: sitl-fly holds the vehicle in the control mode as another controller would
#: (PX4 OFFBOARD position setpoints; ArduPilot GUIDED_NOGPS attitude + thrust by truth)
#: until the daemon, run with `--engage --takeover`, says it servos
HANDOVERS = ("safe", "takeover")


@dataclass(frozen=True)
class FlyOptions:
    autopilot: str
    out: str
    duration_s: float = 120.0
    mavlink: str = ""  # ours; "" = DEFAULT_LINKS
    daemon_mavlink: str = ""
    daemon_config: str = ""  # "" = configs/daemon/emulator_<autopilot>.yaml
    daemon_set: tuple[str, ...] = ()
    settle_s: float = 10.0
    boot_timeout_s: float = 120.0
    handover: str = "safe"  # safe | takeover (see HANDOVERS)
    companion: str = ""  # the `companion` executable; "" = this installation's
    start_W_m: tuple[float, float, float] | None = None  # None: the scenario's start
    check_refusal: bool = False  # after the flight: an engage without --takeover, refused
    kill_after_s: float = 0.0  # > 0: SIGKILL the daemon this long after it servos

    def __post_init__(self) -> None:
        if self.handover not in HANDOVERS:
            raise ValueError(f"--handover {self.handover!r}: one of {', '.join(HANDOVERS)}")


class Flight:
    """The flight's link and state; ``pump`` is the one loop (messages, bridge, truth
    log, setpoint stream)."""

    def __init__(self, o: FlyOptions, world: Any, cam_cfg: Any) -> None:
        os.environ.setdefault("MAVLINK20", "1")
        from pymavlink import mavutil

        self.o, self.world = o, world
        self.ap = o.autopilot
        self.link = mavutil.mavlink_connection(o.mavlink or DEFAULT_LINKS[self.ap][0],
                                               source_system=254,
                                               source_component=MAV_COMP_ID_CAMERA,
                                               dialect="ardupilotmega")
        self.cam = SitlCamera(world, cam_cfg, BridgeOptions(self.ap))
        self.sysid = 1
        self.mode = ""
        self.armed = False
        self.est_p: np.ndarray | None = None  # the autopilot's local NED estimate
        self.est_v: np.ndarray | None = None  # and its velocity
        self.est_yaw = 0.0
        self.target_W: np.ndarray | None = None  # position hold by truth (world frame)
        self.hold = "position"  # how target_W is held: position | attitude (GUIDED_NOGPS)
        self.hover_throttle = 0.0  # for the attitude hold (ATTITUDE_TARGET in GUIDED)
        self.integral_m_s = 0.0
        self.thrusts: list[tuple[float, float]] = []  # (local t, ATTITUDE_TARGET.thrust)
        self.params: dict[str, float] = {}
        self.acks: list[tuple[int, int]] = []
        self.rows: list[list[object]] = []
        self._next = {"hb": 0.0, "sp": 0.0, "row": 0.0, "req": 0.0}
        self.texts: list[str] = []
        self.phase = "boot"  # boot | takeoff | settle | daemon | land (truth.csv "demand")

    # --- the loop ------------------------------------------------------------------
    def pump(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while True:
            now = time.monotonic()
            m = self.link.recv_match(blocking=True, timeout=max(0.0, min(0.005, end - now)))
            while m is not None:
                self._on(m, time.monotonic())
                m = self.link.recv_match(blocking=False)
            now = time.monotonic()
            self.cam.tick(now)
            self._periodic(now)
            if now >= end:
                return

    def _on(self, m: Any, t: float) -> None:
        if m.get_srcSystem() != self.sysid or m.get_srcComponent() != 1:
            return
        self.cam.feed(m, t)
        k = m.get_type()
        if k == "HEARTBEAT" and m.autopilot != 8:
            self.armed = bool(m.base_mode & 128)
            if self.ap == "px4":
                main, sub = (m.custom_mode >> 16) & 0xFF, (m.custom_mode >> 24) & 0xFF
                self.mode = PX4_NAMES.get((main, sub if main == 4 else 0), f"{main}.{sub}")
            else:
                self.mode = AP_NAMES.get(m.custom_mode, str(m.custom_mode))
        elif k == "LOCAL_POSITION_NED":
            self.est_p = np.array([m.x, m.y, m.z])
            self.est_v = np.array([m.vx, m.vy, m.vz])
        elif k == "ATTITUDE":
            self.est_yaw = float(m.yaw)
        elif k == "ATTITUDE_TARGET":
            self.thrusts = [*self.thrusts[-199:], (t, float(m.thrust))]
        elif k == "PARAM_VALUE":
            self.params[str(m.param_id)] = float(m.param_value)
        elif k == "COMMAND_ACK":
            self.acks.append((int(m.command), int(m.result)))
        elif k == "STATUSTEXT":
            self.texts.append(str(m.text))

    def _periodic(self, now: float) -> None:
        n = self._next
        if now >= n["hb"]:
            self.link.mav.heartbeat_send(6, 8, 0, 0, 4)  # GCS, INVALID, active
            n["hb"] = now + 1.0
        if now >= n["req"]:
            request_truth(self.link, self.ap, self.sysid, 100.0)
            # LOCAL_POSITION_NED: the estimate to correct; ATTITUDE_TARGET: the hover;
            # HEARTBEAT at 10 Hz: the mode in truth.csv to 0.1 s (our link only)
            for mid, hz in ((32, 50.0), (83, 20.0), (0, 10.0)):
                self.link.mav.command_long_send(self.sysid, 1, 511, 0, mid, 1e6 / hz,
                                                0, 0, 0, 0, 0)
            n["req"] = now + 5.0
        if self.target_W is not None and now >= n["sp"]:
            dt = min(0.1, now - n["sp"] + (0.02 if self.hold == "attitude" else 0.05))
            self._setpoint() if self.hold == "position" else self._attitude(dt)
            n["sp"] = now + (0.02 if self.hold == "attitude" else 0.05)
        if now >= n["row"] and self.cam.pose is not None:
            self._row()
            n["row"] = now + 0.02

    def _row(self) -> None:
        p = self.cam.pose
        assert p is not None
        q = R_to_quat_wxyz(p.R_WB)
        e = R_WB_to_euler(p.R_WB)
        nan = float("nan")
        # the control mode is the daemon's only while it flies (loopback's metrics look
        # for it): sitl-fly's own hold (also during the daemon phase) is marked as ours
        ours = self.phase != "daemon" or self.target_W is not None
        tag = "orphan" if self.phase == "orphan" else "sitl-fly"  # after --kill-after
        mode = f"{self.mode}({tag})" if ours and self.mode in OURS else self.mode
        self.rows.append([f"{p.t_boot_s:.4f}", *(f"{x:.6f}" for x in (
            *p.p_W_m, *p.v_W_m_s, *q, *e, *p.omega_B_rad_s)), nan, nan, nan, nan, nan,
            mode, int(self.armed), self.phase])

    def _setpoint(self) -> None:
        """Position (and yaw 0 by truth) in the estimator's frame: estimate + truth
        error, the correction clipped to 1 m (a slow, bounded approach), with the
        estimator's velocity error as feed-forward (estimate - truth): the autopilot's
        velocity loop then acts on ``k_p err - v_truth``, so its estimator's velocity
        error does not move the hold (PX4 SIH's wandered by +-0.7 m without it; PX4
        only: ArduCopter's hold was fine with none and is flown as before)."""
        pose = self.cam.pose
        if pose is None or self.est_p is None or self.target_W is None:
            return
        err = self.target_W - pose.p_W_m
        nrm = float(np.linalg.norm(err))
        if nrm > 1.0:
            err *= 1.0 / nrm
        sp = self.est_p + err
        ff = self.est_v - pose.v_W_m_s if self.est_v is not None and self.ap == "px4" \
            else np.zeros(3)  # ArduCopter SITL's estimator holds within 0.1 m without
        yaw_truth = R_WB_to_euler(pose.R_WB)[2]
        yaw = self.est_yaw - yaw_truth  # truth yaw 0: the target straight ahead
        self.link.mav.set_position_target_local_ned_send(
            0, self.sysid, 1, 1, 0b100111000000, float(sp[0]), float(sp[1]), float(sp[2]),
            float(ff[0]), float(ff[1]), float(ff[2]), 0, 0, 0, float(yaw), 0)

    def _attitude(self, dt: float) -> None:
        """GUIDED_NOGPS: attitude (heading 0 by truth) + throttle from the truth
        (:func:`sim_bridge.sitl_hold.attitude_hold`), SET_ATTITUDE_TARGET, rates ignored."""
        pose = self.cam.pose
        if pose is None or self.target_W is None:
            return
        yaw_truth = R_WB_to_euler(pose.R_WB)[2]
        c = attitude_hold(pose.p_W_m, pose.v_W_m_s, self.target_W, 0.0,
                          self.hover_throttle, self.integral_m_s, dt)
        self.integral_m_s = c.integral_m_s
        # the estimator's heading for truth heading 0; roll/pitch are about the vertical
        q = R_to_quat_wxyz(euler_to_R_WB(c.roll_rad, c.pitch_rad,
                                         self.est_yaw - yaw_truth))
        self.link.mav.set_attitude_target_send(0, self.sysid, 1, 7,
                                               [float(x) for x in q], 0, 0, 0, c.throttle)

    # --- commands ----------------------------------------------------------------------
    def command(self, cmd: int, *p: float, timeout_s: float = 3.0) -> int | None:
        self.acks.clear()
        pp = (list(p) + [0.0] * 7)[:7]
        self.link.mav.command_long_send(self.sysid, 1, cmd, 0, *pp)
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            self.pump(0.05)
            for c, r in self.acks:
                if c == cmd:
                    return r
        return None

    def set_mode(self, name: str, timeout_s: float = 5.0) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if self.ap == "px4":
                main, sub = PX4_MODES[name]
                self.command(176, 1, main, sub, timeout_s=1.0)
            else:
                self.command(176, 1, AP_MODES[name], timeout_s=1.0)
            self.pump(0.3)
            if self.mode == name:
                return True
        return self.mode == name

    def wait(self, what: str, cond: Any, timeout_s: float) -> None:
        end = time.monotonic() + timeout_s
        while not cond():
            if time.monotonic() > end:
                raise FlightError(f"timed out after {timeout_s:g} s waiting for {what}")
            self.pump(0.1)

    def say(self, text: str) -> None:
        print(f"sitl-fly: {text}", flush=True)
        self.link.mav.statustext_send(6, f"sitl-fly: {text}"[:50].encode())


def fly(o: FlyOptions, scenario: str | None = None) -> dict[str, Any]:
    """The whole flight; returns the metrics (also written to OUT/metrics.json)."""
    from sim_bridge.emulator_config import load_emulator
    from sim_bridge.world_config import load_world

    out = Path(o.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    for stem in ("companion", "companion_refuse"):
        (out / f"{stem}.session").unlink(missing_ok=True)
    cfg, doc = load_emulator(scenario, o.autopilot)
    world = load_world(doc, source=cfg.source)
    cam = dataclasses.replace(cfg.camera, mjpeg_port=0)
    f = Flight(o, world, cam)
    start_W = np.asarray(o.start_W_m or world.initial.p_W_m, dtype=float)
    rc = -1
    extra: dict[str, Any] = {}
    try:
        f.say(f"waiting for {o.autopilot} (heartbeat, truth, estimator)")
        hb = f.link.wait_heartbeat(timeout=30)
        if hb is None:
            raise FlightError("no heartbeat")
        f.sysid = hb.get_srcSystem()
        f.wait("the truth origin (fix while disarmed)", lambda: f.cam.origin_known
               and f.cam.pose is not None, o.boot_timeout_s)
        f.wait("the autopilot's position estimate", lambda: f.est_p is not None,
               o.boot_timeout_s)
        if o.autopilot == "px4":  # offboard loss -> Hold, not Position (descends w/o RC)
            import struct

            v = struct.unpack("<f", struct.pack("<i", 5))[0]  # PX4: int params byte-wise
            f.link.mav.param_set_send(f.sysid, 1, b"COM_OBL_RC_ACT", v, 6)
        f.phase = "takeoff"
        _takeoff(f, start_W, o)
        f.phase = "settle"
        f.say(f"at the start, error {truth_err(f, start_W):.3f} m; settling {o.settle_s:g} s")
        f.pump(o.settle_s)
        _steady_at(f, start_W)
        if o.handover == "safe":
            if not f.set_mode(SAFE[o.autopilot]):
                raise FlightError(f"{SAFE[o.autopilot]} refused")
            f.target_W = None  # the safe mode holds it now
            f.pump(2.0)
        elif o.autopilot == "ardupilot":
            nogps_hold(f, start_W)
        rc, extra["kill"] = run_daemon(f, o, out, takeover=o.handover == "takeover",
                                       kill_after_s=o.kill_after_s)  # stops it itself
        if o.check_refusal and f.armed:
            extra["refusal"] = check_refusal(f, o, out, start_W)
    except (FlightError, OSError, KeyboardInterrupt) as exc:
        f.say(f"aborted: {exc}")
    finally:
        _land(f, o)
        write_truth(out, f.rows)
        f.cam.close()
    return sitl_metrics(out, o.autopilot, o.duration_s, rc, daemon_config(o),
                        {**f.cam.status(), "end_armed": f.armed, "end_mode": f.mode},
                        CONTROL[o.autopilot], extra)


def _takeoff(f: Flight, start_W: np.ndarray, o: FlyOptions) -> None:
    if o.autopilot == "px4":
        f.target_W = f.cam.pose.p_W_m.copy()  # stream first: OFFBOARD wants a setpoint
        f.pump(0.5)
        f.wait("arming", lambda: f.command(400, 1, timeout_s=1.0) == 0 or f.armed, 60.0)
        if not f.set_mode("OFFBOARD"):
            raise FlightError("OFFBOARD refused for the position hold")
    else:
        if not f.set_mode("GUIDED"):
            raise FlightError("GUIDED refused")
        f.wait("arming", lambda: f.command(400, 1, timeout_s=1.0) == 0 or f.armed, 90.0)
        f.command(22, 0, 0, 0, 0, 0, 0, float(-start_W[2]))  # NAV_TAKEOFF to the height
        f.wait("the climb", lambda: f.cam.pose is not None
               and f.cam.pose.p_W_m[2] < start_W[2] + 0.5, 60.0)
    f.target_W = start_W
    try:  # the autopilots' own position holds wander by 0.1-0.5 m (estimator noise)
        f.wait("the start pose", lambda: truth_err(f, start_W) < START_TOL_M, 60.0)
    except FlightError:
        if truth_err(f, start_W) > START_MAX_M:
            raise
        f.say(f"start pose not within {START_TOL_M} m in 60 s (error "
              f"{truth_err(f, start_W):.2f} m): going on")


def _steady_at(f: Flight, start_W: np.ndarray) -> None:
    """Wait until the vehicle is within START_TOL_M of the start and slower than
    STEADY_MAX_M_S (truth), at most STEADY_WAIT_S; say how it is handed over."""
    def speed() -> float:
        return float(np.linalg.norm(f.cam.pose.v_W_m_s)) if f.cam.pose else math.inf

    try:
        f.wait("the vehicle steady at the start", lambda: truth_err(f, start_W) <
               START_TOL_M and speed() < STEADY_MAX_M_S, STEADY_WAIT_S)
    except FlightError:
        f.say(f"not steady at the start within {STEADY_WAIT_S:g} s: going on")
    f.say(f"hand-over at {truth_err(f, start_W):.3f} m from the start, {speed():.3f} m/s")


def _land(f: Flight, o: FlyOptions) -> None:
    """Hold, then land and disarm; every step retried, whatever failed before."""
    try:
        f.target_W = None
        if f.armed:
            f.set_mode(SAFE[o.autopilot])
            f.pump(1.0)
            f.say("landing")
            f.set_mode("LAND")
            end = time.monotonic() + 90.0
            while f.armed and time.monotonic() < end:
                f.pump(0.5)
            if f.armed:
                f.command(400, 0)
        f.say(f"done: armed={f.armed} mode={f.mode}")
    except Exception as exc:  # the link itself failed: nothing more we can command
        print(f"sitl-fly: error while landing: {exc}", flush=True)


def add_parser(sub: Any) -> None:
    s = sub.add_parser("sitl-fly", help="take off on a real SITL, hand over to `companion "
                       "run --engage`, measure by SITL truth, land (docs/sitl.md)")
    s.add_argument("config", nargs="?", default=None,
                   help="emulator scenario YAML (world + camera; default: built-in)")
    s.add_argument("--autopilot", choices=["ardupilot", "px4"], required=True)
    s.add_argument("--mavlink", default="", help="our link (default px4 udpin:127.0.0.1:"
                   "14550, ardupilot tcp:127.0.0.1:5762)")
    s.add_argument("--daemon-mavlink", default="", help="the daemon's link (default px4 "
                   "udpin:127.0.0.1:14540, ardupilot tcp:127.0.0.1:5760)")
    s.add_argument("--daemon-config", default="",
                   help="daemon YAML (default configs/daemon/emulator_<autopilot>.yaml)")
    s.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="passed to `companion run --set` (repeatable)")
    s.add_argument("--duration", type=float, default=120.0, help="servoing time [s]")
    s.add_argument("--settle", type=float, default=10.0, help="hold at the start [s]")
    s.add_argument("--handover", choices=HANDOVERS, default="safe",
                   help="safe: the safe mode holds the vehicle at the engage (documented); "
                        "takeover: sitl-fly holds it in the control mode (PX4 OFFBOARD, "
                        "ArduPilot GUIDED_NOGPS) and the daemon takes over "
                        "(`companion run --engage --takeover`)")
    s.add_argument("--companion", default="", metavar="EXE",
                   help="the `companion` executable to fly (default: this installation's)")
    s.add_argument("--start", default=None, metavar="N,E,D",
                   help="fly to this start position (world frame) instead of the scenario's")
    s.add_argument("--check-refusal", action="store_true",
                   help="after the flight: hold in the control mode again, run the daemon "
                        "without --takeover; its refusal must hand the vehicle to the safe "
                        "mode (metrics: refusal)")
    s.add_argument("--kill-after", type=float, default=0.0, metavar="S",
                   help="SIGKILL the daemon S s after it servos (what the autopilot does "
                        "with an orphan; metrics: kill)")
    s.add_argument("--out", required=True, help="output directory")


def run(args: Any) -> int:
    o = FlyOptions(args.autopilot, args.out, float(args.duration), args.mavlink,
                   args.daemon_mavlink, args.daemon_config, tuple(args.set),
                   float(args.settle), handover=args.handover, companion=args.companion,
                   start_W_m=parse_triple(args.start, "--start") if args.start else None,
                   check_refusal=bool(args.check_refusal), kill_after_s=float(args.kill_after))
    res = fly(o, args.config)
    print("sitl-fly: " + json.dumps({k: res.get(k) for k in (
        "error_at_sitl_s", "setpoint_rate_hz", "latency_ms_p50", "engage_time_s",
        "daemon_exit_code", "converged")}), flush=True)
    return 0 if res.get("converged") else 1
