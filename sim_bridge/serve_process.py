"""`sim-bridge serve` as a child process: the one way the loopback tool, the tests and the
benchmarks start, watch and stop the emulator (edge module).

The emulator prints ``sim-bridge serve READY {json}`` once its link and camera are up
and ``sim-bridge serve STATUS {json}`` (every counter) when it stops; a reader thread
keeps all of its output so neither line is lost and the pipe never fills.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

READY = "sim-bridge serve READY "
STATUS = "sim-bridge serve STATUS "


def stop_process(proc: subprocess.Popen[Any], timeout_s: float = 15.0) -> int:
    """SIGTERM, then SIGKILL after ``timeout_s``; the exit code."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
    return int(proc.wait())


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A free loopback port for UDP (default) or TCP (``socket.SOCK_STREAM``)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def link_urls(autopilot: str) -> tuple[str, str]:
    """(emulator URL, client URL) on a free port, as each autopilot's SITL offers its
    link: PX4 sends UDP to the client, ArduPilot serves TCP."""
    if autopilot == "px4":
        port = free_port(socket.SOCK_DGRAM)
        return f"udpout:127.0.0.1:{port}", f"udpin:127.0.0.1:{port}"
    port = free_port(socket.SOCK_STREAM)
    return f"tcpin:127.0.0.1:{port}", f"tcp:127.0.0.1:{port}"


def process_cpu_s(pid: int, last: float = 0.0) -> float:
    """A live process's CPU time so far (user + system, /proc), else ``last``."""
    try:
        f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return last


def child_env() -> dict[str, str]:
    """Environment for our child processes: MAVLink 2, unbuffered output."""
    return dict(os.environ, MAVLINK20="1", PYTHONUNBUFFERED="1")


@dataclass
class ServeProcess:
    proc: subprocess.Popen[str]
    ready: dict[str, Any]  # the READY line's JSON (urls, camera, ...)
    lines: list[str] = field(default_factory=list)  # all output so far
    _reader: threading.Thread | None = None

    @property
    def camera_url(self) -> str:
        return str(self.ready["camera"])

    def output(self) -> str:
        return "".join(self.lines)

    def stop(self, timeout_s: float = 15.0) -> dict[str, Any] | None:
        """SIGTERM (SIGKILL after ``timeout_s``); the STATUS line's JSON, if printed."""
        stop_process(self.proc, timeout_s)
        if self._reader is not None:
            self._reader.join(5.0)
        for line in self.lines:
            if line.startswith(STATUS):
                return dict(json.loads(line[len(STATUS):]))
        return None

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10.0)


def start_serve(args: Sequence[str], cwd: str | Path | None = None,
                ready_timeout_s: float = 60.0) -> ServeProcess:
    """Start ``sim-bridge serve ARGS...`` and wait for its READY line; raise with its
    output if it exits or stays silent for ``ready_timeout_s``."""
    cmd = [sys.executable, "-m", "sim_bridge.cli", "serve", *args]
    proc = subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, env=child_env())
    lines: list[str] = []
    ready = threading.Event()

    def reader() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line)
            if line.startswith(READY):
                ready.set()
        ready.set()  # EOF: it exited

    th = threading.Thread(target=reader, daemon=True)
    th.start()
    ready.wait(ready_timeout_s)
    info = next((x for x in lines if x.startswith(READY)), None)
    if info is None:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10.0)
        raise RuntimeError("sim-bridge serve did not start: " + "".join(lines))
    return ServeProcess(proc, json.loads(info[len(READY):]), lines, th)
