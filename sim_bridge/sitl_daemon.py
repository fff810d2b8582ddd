"""``sitl-fly``'s hand-overs (edge: a process, its stdout, the link): its GUIDED_NOGPS
hold (:func:`nogps_hold`), ``companion run --engage``
on the SITL, sitl-fly's own hold stopped the moment the daemon commands, the flight
watched; and the hand-over failure checks (docs/sitl.md): an engage refused (no
``--takeover`` while sitl-fly holds the control mode) and a daemon killed mid-servo.
"""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from sim_bridge.serve_process import child_env, stop_process
from sim_bridge.sitl_hold import DaemonLog, line_time_s

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_LINKS = {"px4": ("udpin:127.0.0.1:14550", "udpin:127.0.0.1:14540"),
                 "ardupilot": ("tcp:127.0.0.1:5762", "tcp:127.0.0.1:5760")}
SAFE = {"px4": "HOLD", "ardupilot": "BRAKE"}
CONTROL = {"px4": "OFFBOARD", "ardupilot": "GUIDED_NOGPS"}
COMMANDING = ("-> PRESTREAM", "-> ENGAGING", "-> SERVO", "-> FAILSAFE")
WATCH_S = 10.0  # watched after a failure (the refusal, the kill) before taking it back
GUID_OPTIONS_THRUST = 8.0  # ArduPilot: SET_ATTITUDE_TARGET thrust is a throttle


class FlightError(RuntimeError):
    pass


def truth_err(f: Any, target: np.ndarray) -> float:
    return float(np.linalg.norm(f.cam.pose.p_W_m - target)) if f.cam.pose else math.inf


def daemon_config(o: Any) -> str:
    return o.daemon_config or str(ROOT / "configs" / "daemon" / f"emulator_{o.autopilot}.yaml")


def daemon_cmd(f: Any, o: Any, out: Path, takeover: bool, stem: str,
               duration_s: float) -> list[str]:
    """``companion run`` with the shipped config and defaults (its safe mode chosen by
    the daemon itself), the tlog and session marker in OUT."""
    cmd = [o.companion or str(Path(sys.executable).parent / "companion"), "run",
           daemon_config(o), "--mavlink", o.daemon_mavlink or DEFAULT_LINKS[o.autopilot][1],
           "--camera", f.cam.url, "--engage", "--duration", f"{duration_s:g}",
           "--tlog", str(out / f"{stem}.tlog"),
           "--set", f"daemon.session_file={out / (stem + '.session')}"]
    if takeover:
        cmd += ["--takeover"]
    for kv in o.daemon_set:
        cmd += ["--set", kv]
    return cmd


def run_daemon(f: Any, o: Any, out: Path, *, takeover: bool, stem: str = "companion",
               duration_s: float | None = None, phase: str = "daemon",
               kill_after_s: float = 0.0) -> tuple[int, dict[str, Any]]:
    """Start the daemon, stop sitl-fly's hold as soon as it commands (its stdout shows
    PRESTREAM / SERVO / FAILSAFE), watch until it exits; take the vehicle back on a
    foreign mode, a failsafe (after WATCH_S) or no engage within 60 s. With
    ``kill_after_s``: SIGKILL that long after SERVO, then watch WATCH_S (what the
    autopilot does with an orphan). Returns (exit code, the kill's record)."""
    dur = o.duration_s if duration_s is None else duration_s
    cmd = daemon_cmd(f, o, out, takeover, stem, dur)
    f.say("handing over: " + " ".join(cmd[1:3]) + " ... --engage"
          + (" --takeover" if takeover else ""))
    f.phase = phase
    log_path = out / f"{stem}.txt"
    with open(log_path, "w", encoding="utf-8") as fh:
        d = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, text=True,
                             env=child_env(), cwd=out)
    log = DaemonLog(log_path)
    t_req = time.monotonic()
    limit = t_req + dur + 90.0
    control, safe = CONTROL[o.autopilot], SAFE[o.autopilot]
    t_servo: float | None = None
    kill: dict[str, Any] = {}
    try:
        while d.poll() is None and time.monotonic() < limit:
            f.pump(0.02 if f.target_W is not None else 0.2)
            if f.target_W is not None and log.said(*COMMANDING):
                f.target_W = None  # the daemon streams now (or handed over): ours stop
                f.say("the daemon commands: our hold stops")
            if t_servo is None and log.said("-> SERVO"):
                t_servo = time.monotonic()
            if kill_after_s > 0 and t_servo is not None and \
                    time.monotonic() - t_servo >= kill_after_s:
                kill = _kill(f, d)
                break
            if log.said("-> FAILSAFE"):
                f.pump(WATCH_S if phase != "daemon" else 3.0)  # its safe mode holds it
                f.say("the daemon failed safe: taking the vehicle back")
                break
            if f.mode not in (control, safe, "") and f.armed:
                f.say(f"mode {f.mode} during the daemon's flight: taking it back")
                break
            if t_servo is None and not log.said("-> FAILSAFE") and \
                    time.monotonic() - t_req > 60.0:
                f.say("the daemon did not engage within 60 s: taking it back")
                break
    finally:
        f.target_W = None
        rc = stop_process(d, 10.0) if d.poll() is None else int(d.returncode)
        f.phase = "land"
    return rc, kill


def _kill(f: Any, d: subprocess.Popen[str]) -> dict[str, Any]:
    """SIGKILL mid-servo; the autopilot's own reaction watched for WATCH_S."""
    pose = f.cam.pose
    t_kill = pose.t_boot_s if pose is not None else None
    d.send_signal(signal.SIGKILL)
    d.wait()
    f.say("killed the daemon (SIGKILL) mid-servo: watching the autopilot")
    f.phase = "orphan"
    f.pump(WATCH_S)
    return {"t_kill_s": t_kill, "mode_at_kill": f.mode}


def check_refusal(f: Any, o: Any, out: Path, start_W: np.ndarray) -> dict[str, Any]:
    """After the flight (vehicle in the safe mode): sitl-fly holds it in the control mode
    again, then ``companion run --engage`` WITHOUT ``--takeover``: the daemon must refuse
    and hand the vehicle to the safe mode. Returns the daemon's lines (autopilot time);
    the mode and height after them are computed from truth.csv (sitl_metrics)."""
    f.pump(5.0)  # the end-of-servo hand-over: the safe mode watched first
    f.phase = "check"
    try:
        if o.autopilot == "ardupilot":
            f.target_W = start_W  # BRAKE -> GUIDED (position) -> GUIDED_NOGPS (attitude)
            f.hold = "position"
            if not f.set_mode("GUIDED"):
                raise FlightError("GUIDED refused")
            f.pump(4.0)
            nogps_hold(f, start_W)
        else:
            f.hold, f.target_W = "position", start_W
            f.pump(0.5)
            if not f.set_mode("OFFBOARD"):
                raise FlightError("OFFBOARD refused")
            f.pump(5.0)
    except FlightError as exc:
        f.say(f"refusal check not done: {exc}")
        return {"error": str(exc)}
    rc, _ = run_daemon(f, o, out, takeover=False, stem="companion_refuse",
                          duration_s=20.0, phase="check")
    log = DaemonLog(out / "companion_refuse.txt")
    refused = log.line_with("engage refused")
    req = log.line_with(f"requested {SAFE[o.autopilot]}")
    ack = log.line_with("(COMMAND_ACK")
    return {"exit_code": rc, "refused_line": refused, "t_refused_s": line_time_s(refused),
            "t_requested_s": line_time_s(req),
            "t_ack_s": float(ack.rsplit("t=", 1)[1].rstrip(")")) if ack else None,
            "ack_line": ack}


def nogps_hold(f: Any, start_W: np.ndarray) -> None:
    """ArduPilot: from sitl-fly's GUIDED position hold to its GUIDED_NOGPS attitude hold
    (another controller holding the vehicle in the control mode). The hover throttle is
    GUIDED's (ATTITUDE_TARGET.thrust, the median of the last 2 s); GUID_OPTIONS bit 3 is
    set first (thrust = throttle), so the daemon setting it at the engage does not change
    what this hold's thrust means."""
    recent = [x for t, x in f.thrusts if t > time.monotonic() - 2.0]
    if len(recent) < 10:
        raise FlightError(f"no hover throttle in GUIDED ({len(recent)} ATTITUDE_TARGET)")
    f.hover_throttle = float(np.median(recent))
    f.wait("GUID_OPTIONS bit 3 (PARAM_VALUE)", lambda: _guid_options(f), 10.0)
    f.integral_m_s = 0.0
    f.hold = "attitude"  # streams at once (ArduCopter needs no pre-stream, nor minds one)
    f.pump(0.5)
    if not f.set_mode("GUIDED_NOGPS"):
        raise FlightError("GUIDED_NOGPS refused for the attitude hold")
    f.pump(5.0)
    f.say(f"GUIDED_NOGPS attitude hold (hover {f.hover_throttle:.3f}): error "
          f"{truth_err(f, start_W):.3f} m")


def _guid_options(f: Any) -> bool:
    v = f.params.get("GUID_OPTIONS")
    if v is not None and round(v) & int(GUID_OPTIONS_THRUST):
        return True
    f.link.mav.param_set_send(f.sysid, 1, b"GUID_OPTIONS",
                              float(round(v or 0.0) | int(GUID_OPTIONS_THRUST)), 6)
    f.pump(0.5)
    return False
