"""Loopback flights with a restart (for the fault matrix): the daemon SIGKILLed and
started again as a supervisor would (the same command, ``--engage`` included), or the
emulator (the autopilot) stopped and started again mid-flight.

Real processes as in :mod:`tests.daemon_harness`: ``sim-bridge serve`` and ``companion
run --engage`` over MAVLink (PX4: UDP, ArduPilot: TCP) and MJPEG. The restarted daemon
runs in the same working directory (so it finds ``daemon.session_file``); only its
``--tlog`` differs (``companion2.tlog``), so that both runs' logs survive.

An emulator restart models an autopilot reboot: the first ``serve`` is stopped (SIGTERM:
its link and its camera go silent), and after ``restart_after_s`` a second one comes up
on the same MAVLink URL and camera port, hovering where the first left the vehicle (its
clock starts again at 0). If the daemon has exited meanwhile (it does when the camera
goes away while it is not commanding: exit 4), it is started again once the emulator is
back, as ``systemd`` (``Restart=on-failure``) would.
"""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sim_bridge.serve_process import (
    ServeProcess,
    child_env,
    free_port,
    link_urls,
    start_serve,
    stop_process,
)
from tests.daemon_harness import daemon_command, read_truth, serve_config


@dataclass
class Segment:
    """One emulator run: its ground truth and final status."""

    truth: dict[str, np.ndarray]
    modes: list[str]
    status: dict[str, Any]

    def pos(self) -> np.ndarray:
        return np.stack([self.truth["x_m"], self.truth["y_m"], self.truth["z_m"]], axis=1)


@dataclass
class RestartFlight:
    out: Path
    what: str  # "daemon" | "serve"
    stdout1: str  # the first daemon's output
    rc1: int
    stdout2: str  # the restarted daemon's output ("" if it was not restarted)
    rc2: int | None
    tlog1: Path
    tlog2: Path
    segments: list[Segment] = field(default_factory=list)  # one per emulator run
    t_servo_s: float | None = None  # the first daemon's SERVO, autopilot clock
    wall_event_s: float = 0.0  # wall time of the kill / the emulator stop (monotonic)


def _servo_time(text: str) -> float | None:
    for line in text.splitlines():
        if line.startswith("companion: t=") and "-> SERVO:" in line:
            return float(line.split()[1][2:])
    return None


def _wait_sim_time(log: Path, proc: subprocess.Popen[str], t_event_s: float, speed: float,
                   timeout_s: float) -> float | None:
    """Until the autopilot clock reaches ``t_event_s`` (from the daemon's SERVO line and
    the wall clock); returns the SERVO time, None if the daemon never servoed."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end and proc.poll() is None:
        t_servo = _servo_time(log.read_text())
        if t_servo is not None:
            time.sleep(max(0.0, (t_event_s - t_servo) / speed))
            return t_servo
        time.sleep(0.05)
    return None


def _stop(proc: subprocess.Popen[str] | None) -> int | None:
    return None if proc is None else stop_process(proc, 8.0)


def _serve(tmp: Path, cfg: Path, flavour: str, url: str, speed: float, port: int,
           n: int) -> ServeProcess:
    return start_serve([str(cfg), "--autopilot", flavour, "--url", url, "--speed", str(speed),
                        "--mjpeg-port", str(port), "--truth-log", str(tmp / f"truth{n}.csv"),
                        "--status", str(tmp / f"status{n}.json")], cwd=tmp,
                       ready_timeout_s=30.0)


def _segment(tmp: Path, n: int) -> Segment:
    truth, modes = read_truth(tmp / f"truth{n}.csv")
    st = tmp / f"status{n}.json"
    return Segment(truth, modes, json.loads(st.read_text()) if st.exists() else {})


def fly_with_restart(tmp: Path, flavour: str, what: str, t_event_s: float,
                     speed: float = 1.0, servo_s: float = 60.0, restart_after_s: float = 0.5,
                     observe_s: float = 12.0, daemon_set: tuple[str, ...] = (),
                     faults: list[dict[str, Any]] | None = None,
                     stale_set: bool = True) -> RestartFlight:
    """Fly; at ``t_event_s`` (autopilot clock) SIGKILL the daemon (``what="daemon"``) or
    stop the emulator (``"serve"``); restart it after ``restart_after_s`` wall seconds;
    watch the restarted side for ``observe_s`` wall seconds. ``stale_set=False``: the
    product's ``link.attitude_stale_s`` (no STALE_SET)."""
    if what not in ("daemon", "serve"):
        raise ValueError(f"what must be 'daemon' or 'serve', got {what!r}")
    tmp.mkdir(parents=True, exist_ok=True)
    (tmp / "companion.session").unlink(missing_ok=True)
    cfg = serve_config(tmp, flavour, faults)
    s_url, d_url = link_urls(flavour)
    port = free_port(socket.SOCK_STREAM)
    camera = f"http://127.0.0.1:{port}/stream.mjpg"
    tlog1, tlog2 = tmp / "companion.tlog", tmp / "companion2.tlog"
    env = child_env()

    def daemon(n: int, tlog: Path) -> subprocess.Popen[str]:
        cmd = daemon_command(flavour, d_url, camera, tlog, servo_s, daemon_set=daemon_set,
                             stale_set=stale_set)
        log = open(tmp / f"daemon{n}.txt", "w")  # noqa: SIM115 - closed with the process
        return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, text=True,
                                env=env, cwd=tmp)

    serve: ServeProcess | None = _serve(tmp, cfg, flavour, s_url, speed, port, 1)
    d1: subprocess.Popen[str] | None = None
    d2: subprocess.Popen[str] | None = None
    n_serve = 1
    try:
        d1 = daemon(1, tlog1)
        t_servo = _wait_sim_time(tmp / "daemon1.txt", d1, t_event_s, speed, 60.0)
        wall_event = time.monotonic()
        if what == "daemon":
            d1.send_signal(signal.SIGKILL)
            d1.wait(10.0)
            time.sleep(restart_after_s)
            d2 = daemon(2, tlog2)
        else:
            assert serve is not None
            serve.stop()
            serve = None
            truth, _ = read_truth(tmp / "truth1.csv")
            p_last = [float(truth[k][-1]) for k in ("x_m", "y_m", "z_m")]
            cfg2 = serve_config(tmp, flavour, faults, extra={"initial": {"p_W_m": p_last}})
            time.sleep(restart_after_s)
            serve = _serve(tmp, cfg2, flavour, s_url, speed, port, 2)
            n_serve = 2
            if d1.poll() is not None:  # exited meanwhile: the supervisor starts it again
                d2 = daemon(2, tlog2)
        time.sleep(observe_s)
    finally:
        rc2 = _stop(d2)
        rc1 = _stop(d1)
        if serve is not None:
            serve.stop()
    text = (tmp / "daemon2.txt").read_text() if d2 is not None else ""
    f = RestartFlight(tmp, what, (tmp / "daemon1.txt").read_text(), -1 if rc1 is None else rc1,
                      text, rc2, tlog1, tlog2, t_servo_s=t_servo, wall_event_s=wall_event)
    f.segments = [_segment(tmp, n) for n in range(1, n_serve + 1)]
    return f
