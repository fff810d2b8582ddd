"""Shared helpers of the emulator tests: start a real ``sim-bridge serve`` process on free
ports, connect a real pymavlink client to it, wait for messages."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil

REPO = Path(__file__).resolve().parents[1]


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Served:
    proc: subprocess.Popen[str]
    url: str  # the emulator's side
    client_url: str  # what a client connects to
    mjpeg_port: int
    status_path: Path
    truth_path: Path
    frames_path: Path
    ready: dict[str, Any]

    @property
    def camera_url(self) -> str:
        return str(self.ready["camera"])

    def stop(self, timeout_s: float = 15.0) -> dict[str, Any]:
        """SIGTERM, wait, return the final STATUS line's JSON."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        out, _ = self.proc.communicate(timeout=timeout_s)
        assert self.proc.returncode == 0, f"rc={self.proc.returncode}:\n{out}"
        for line in out.splitlines():
            if line.startswith("sim-bridge serve STATUS "):
                return json.loads(line.split(" ", 3)[3])
        raise AssertionError(f"no STATUS line; rc={self.proc.returncode}, output:\n{out}")

    def status(self) -> dict[str, Any]:
        return json.loads(self.status_path.read_text())


def start_serve(tmp: Path, *args: str, flavour: str = "px4", camera: bool = False,
                speed: float = 1.0, config: str | None = None) -> Served:
    if flavour == "px4":
        port = free_port(socket.SOCK_DGRAM)
        url, client = f"udpout:127.0.0.1:{port}", f"udpin:127.0.0.1:{port}"
    else:
        port = free_port(socket.SOCK_STREAM)
        url, client = f"tcpin:127.0.0.1:{port}", f"tcp:127.0.0.1:{port}"
    mj = free_port(socket.SOCK_STREAM)
    st, tr, fr = tmp / "status.json", tmp / "truth.csv", tmp / "frames.csv"
    cmd = [sys.executable, "-m", "sim_bridge.cli", "serve", *([config] if config else []),
           "--autopilot", flavour, "--url", url, "--speed", str(speed), "--status", str(st),
           "--truth-log", str(tr), "--frames-log", str(fr), *args]
    cmd += ["--mjpeg-port", str(mj)] if camera else ["--no-camera"]
    env = dict(os.environ, MAVLINK20="1", PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, env=env)
    assert proc.stdout is not None
    t_end = time.monotonic() + 60.0
    while True:
        line = proc.stdout.readline()
        if line.startswith("sim-bridge serve READY "):
            ready = json.loads(line.split(" ", 3)[3])
            break
        if (not line and proc.poll() is not None) or time.monotonic() > t_end:
            proc.kill()
            raise AssertionError(f"serve did not start: {line!r} {proc.stdout.read()}")
    return Served(proc, url, client, mj, st, tr, fr, ready)


@contextlib.contextmanager
def served(tmp: Path, *args: str, **kw: Any) -> Iterator[Served]:
    s = start_serve(tmp, *args, **kw)
    try:
        yield s
    finally:
        if s.proc.poll() is None:
            s.proc.kill()
            s.proc.wait(10)


def client(s: Served, timeout_s: float = 20.0) -> Any:
    """A pymavlink client (sysid 255, MAVLink 2) that has seen the emulator's HEARTBEAT."""
    t_end = time.monotonic() + timeout_s
    while True:
        try:
            c = mavutil.mavlink_connection(s.client_url, source_system=255,
                                           source_component=190, dialect="ardupilotmega")
            break
        except (ConnectionRefusedError, OSError):
            if time.monotonic() > t_end:
                raise
            time.sleep(0.2)
    with contextlib.suppress(OSError, AttributeError):  # room for bursts of telemetry
        c.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    c.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID,
                         0, 0, 0)  # tcp: reaches the emulator; udpin: nowhere to send yet
    hb = c.wait_heartbeat(timeout=timeout_s)
    assert hb is not None, "no HEARTBEAT from the emulator"
    c.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID,
                         0, 0, 0)
    return c


def wait_msg(c: Any, mtype: str | list[str], timeout_s: float = 5.0,
             cond: Any = None) -> Any:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        m = c.recv_match(type=mtype, blocking=True, timeout=0.05)
        if m is not None and (cond is None or cond(m)):
            return m
    return None


def command(c: Any, cmd: int, *params: float, timeout_s: float = 5.0,
            target_system: int = 1) -> Any:
    p = [*params, *([0.0] * (7 - len(params)))]
    drain(c)  # a full socket buffer would drop the ACK
    c.mav.command_long_send(target_system, 1, cmd, 0, *p)
    return wait_msg(c, "COMMAND_ACK", timeout_s, lambda m: m.command == cmd)


def time_boot_s(c: Any, timeout_s: float = 5.0) -> float:
    """Latest time_boot seen in a time-stamped message (drains what is queued)."""
    m = wait_msg(c, ["ATTITUDE", "HEARTBEAT", "TIMESYNC"], timeout_s,
                 lambda m: m.get_type() == "ATTITUDE")
    assert m is not None
    last = m
    while True:
        n = c.recv_match(type="ATTITUDE", blocking=False)
        if n is None:
            return last.time_boot_ms / 1000.0
        last = n


def drain(c: Any) -> int:
    """Read (and drop) everything queued on the client's socket."""
    n = 0
    while c.recv_match(blocking=False) is not None:
        n += 1
    return n


def sleep_draining(c: Any, wall_s: float) -> None:
    """Sleep while reading the socket, so that nothing is dropped by the kernel."""
    t_end = time.monotonic() + wall_s
    while True:
        drain(c)
        left = t_end - time.monotonic()
        if left <= 0.0:
            return
        time.sleep(min(0.01, left))
