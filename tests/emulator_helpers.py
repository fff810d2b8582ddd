"""Shared helpers of the emulator tests: start a real ``sim-bridge serve`` process on free
ports, connect a real pymavlink client to it, wait for messages."""

from __future__ import annotations

import contextlib
import json
import os
import socket
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil

from sim_bridge import serve_process
from sim_bridge.serve_process import ServeProcess, free_port, link_urls

REPO = Path(__file__).resolve().parents[1]


@dataclass
class Served:
    serve: ServeProcess
    url: str  # the emulator's side
    client_url: str  # what a client connects to
    mjpeg_port: int
    status_path: Path
    truth_path: Path
    frames_path: Path

    @property
    def proc(self) -> subprocess.Popen[str]:
        return self.serve.proc

    @property
    def ready(self) -> dict[str, Any]:
        return self.serve.ready

    @property
    def camera_url(self) -> str:
        return self.serve.camera_url

    def stop(self, timeout_s: float = 15.0) -> dict[str, Any]:
        """SIGTERM, wait, return the final STATUS line's JSON."""
        st = self.serve.stop(timeout_s)
        out = self.serve.output()
        assert self.proc.returncode == 0, f"rc={self.proc.returncode}:\n{out}"
        assert st is not None, f"no STATUS line; rc={self.proc.returncode}, output:\n{out}"
        return st

    def status(self) -> dict[str, Any]:
        return json.loads(self.status_path.read_text())


def start_serve(tmp: Path, *args: str, flavour: str = "px4", camera: bool = False,
                speed: float = 1.0, config: str | None = None) -> Served:
    url, client = link_urls(flavour)
    mj = free_port(socket.SOCK_STREAM)
    st, tr, fr = tmp / "status.json", tmp / "truth.csv", tmp / "frames.csv"
    cmd = [*([config] if config else []),
           "--autopilot", flavour, "--url", url, "--speed", str(speed), "--status", str(st),
           "--truth-log", str(tr), "--frames-log", str(fr), *args]
    cmd += ["--mjpeg-port", str(mj)] if camera else ["--no-camera"]
    try:
        sp = serve_process.start_serve(cmd, cwd=REPO)
    except RuntimeError as exc:
        raise AssertionError(str(exc)) from None
    return Served(sp, url, client, mj, st, tr, fr)


@contextlib.contextmanager
def served(tmp: Path, *args: str, **kw: Any) -> Iterator[Served]:
    s = start_serve(tmp, *args, **kw)
    try:
        yield s
    finally:
        s.serve.kill()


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
