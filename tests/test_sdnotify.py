"""The daemon as a systemd service (issue 14): the unit file passes ``systemd-analyze
verify``, and the daemon speaks sd_notify(3) on a real unix datagram socket: READY=1 once
its link and camera are up, WATCHDOG=1 from its loop at half of WATCHDOG_USEC, STOPPING=1
at the end; outside systemd it sends nothing."""

from __future__ import annotations

import itertools
import os
import shutil
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from companion.daemon.sdnotify import Notifier
from tests.daemon_harness import fly

ROOT = Path(__file__).resolve().parents[1]
UNIT = ROOT / "configs" / "systemd" / "ibvs-companion.service"


class Listener:
    """A bound SOCK_DGRAM socket collecting (wall time, datagram) in a thread."""

    def __init__(self, path: str | bytes) -> None:
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(path)
        self.sock.settimeout(0.1)
        self.got: list[tuple[float, str]] = []
        self._stop = threading.Event()
        self._th = threading.Thread(target=self._run, daemon=True)
        self._th.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            except OSError:
                return
            self.got.append((time.monotonic(), data.decode()))

    def close(self) -> list[tuple[float, str]]:
        time.sleep(0.2)
        self._stop.set()
        self._th.join(timeout=2)
        self.sock.close()
        return self.got


def test_outside_systemd_nothing_is_sent():
    n = Notifier.from_env({}, warn=pytest.fail)
    assert not n.enabled and n.watchdog_interval_s is None
    n.ready("WAIT_LINK")
    n.ping(0.0, "x")
    n.stopping("x")
    assert n.sent == 0


def test_ready_pings_at_half_the_period_and_stopping(tmp_path):
    path = str(tmp_path / "notify.sock")
    rx = Listener(path)
    warnings: list[str] = []
    n = Notifier.from_env({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "2000000"},
                          warnings.append)
    assert n.watchdog_interval_s == 1.0  # half of 2 s
    n.ready("WAIT_TARGET")
    for t in (10.0, 10.4, 10.99, 11.0, 11.5, 12.1):  # the caller's wall seconds
        n.ping(t, "SERVO")
    n.stopping("stopped (DONE)")
    got = [m for _, m in rx.close()]
    assert got == ["READY=1\nSTATUS=WAIT_TARGET", "WATCHDOG=1\nSTATUS=SERVO",
                   "WATCHDOG=1\nSTATUS=SERVO", "WATCHDOG=1\nSTATUS=SERVO",
                   "STOPPING=1\nSTATUS=stopped (DONE)"]  # pings at 10.0, 11.0, 12.1
    assert not warnings


def test_the_abstract_namespace_and_the_watchdog_pid():
    name = f"ibvs-test-{os.getpid()}"
    rx = Listener(b"\0" + name.encode())
    n = Notifier.from_env({"NOTIFY_SOCKET": "@" + name, "WATCHDOG_USEC": "1000000",
                           "WATCHDOG_PID": "1"}, pytest.fail, pid=4242)
    assert n.watchdog_interval_s is None  # the watchdog is another process's
    n.ready("R")
    n.ping(0.0, "x")
    assert [m for _, m in rx.close()] == ["READY=1\nSTATUS=R"]


def test_bad_values_and_a_dead_socket_are_warnings_not_errors(tmp_path):
    w: list[str] = []
    Notifier.from_env({"NOTIFY_SOCKET": "relative/path"}, w.append)
    Notifier.from_env({"NOTIFY_SOCKET": str(tmp_path / "s"), "WATCHDOG_USEC": "soon"},
                      w.append)
    assert "neither a path nor @abstract" in w[0] and "WATCHDOG_USEC='soon'" in w[1]
    n = Notifier.from_env({"NOTIFY_SOCKET": str(tmp_path / "nobody.sock")}, w.append)
    n.ready("R")  # nobody listens: one warning, then silence
    n.ready("R")
    assert len(w) == 3 and "no more notifications" in w[2] and not n.enabled


def test_the_daemon_notifies_systemd_over_a_flight(tmp_path):
    """A lockstep loopback flight (tests/daemon_harness.py) with NOTIFY_SOCKET and a 1 s
    watchdog in the daemon's environment: READY=1 first, then WATCHDOG=1 pings, never
    further apart than the watchdog period (wall time; the requirement), STOPPING=1
    last."""
    path = str(tmp_path / "notify.sock")
    rx = Listener(path)
    os.environ.update(NOTIFY_SOCKET=path, WATCHDOG_USEC="1000000")
    try:
        f = fly(tmp_path / "flight", "px4", servo_s=10.0)
    finally:
        del os.environ["NOTIFY_SOCKET"], os.environ["WATCHDOG_USEC"]
    got = rx.close()
    assert f.rc == 0, f.stdout
    kinds = [m.split("\n")[0] for _, m in got]
    assert kinds[0] == "READY=1" and kinds[-1] == "STOPPING=1", kinds[:3]
    pings = [t for (t, m) in got if m.startswith("WATCHDOG=1")]
    assert len(pings) >= 5, kinds
    gaps = [b - a for a, b in itertools.pairwise(pings)]
    assert max(gaps) < 1.0, max(gaps)  # WATCHDOG_USEC: 1 s
    assert min(gaps) >= 0.5 - 0.01  # half the period, not every pass
    phases = {m.split("STATUS=")[1] for _, m in got if m.startswith("WATCHDOG=1")}
    assert "SERVO" in phases, phases


@pytest.mark.skipif(shutil.which("systemd-analyze") is None,
                    reason="systemd-analyze not installed (Debian package systemd)")
def test_the_unit_passes_systemd_analyze_verify(tmp_path):
    """The shipped unit, with its ExecStart pointed at this checkout's `companion` (verify
    requires the binary to exist): exit 0 and not a line of complaint."""
    companion = str(Path(sys.executable).parent / "companion")
    text = UNIT.read_text(encoding="utf-8")
    assert "ExecStart=/opt/ibvs-companion/venv/bin/companion run " in text
    unit = tmp_path / "ibvs-companion.service"
    unit.write_text(text.replace("/opt/ibvs-companion/venv/bin/companion", companion),
                    encoding="utf-8")
    p = subprocess.run(["systemd-analyze", "verify", str(unit)], capture_output=True,
                       text=True, timeout=60, check=False)
    assert p.returncode == 0 and not p.stdout.strip() and not p.stderr.strip(), \
        (p.stdout, p.stderr)
    for key in ("Type=notify", "WatchdogSec=", "Restart=on-failure"):
        assert key in text
    bad = tmp_path / "bad.service"
    bad.write_text(unit.read_text().replace("Restart=on-failure", "Restart=on-fialure"))
    p = subprocess.run(["systemd-analyze", "verify", str(bad)], capture_output=True,
                       text=True, timeout=60, check=False)
    assert "on-fialure" in p.stderr  # the check reads the file: a typo is reported
