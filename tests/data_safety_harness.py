"""Data-safety flights (tests/test_data_safety_flight.py, benchmarks/kill_campaign.py):
one `sim-bridge serve` session and repeated `companion run --engage` starts, SIGKILLed at
random moments (:func:`kill_run`), and the checks of their tlogs (:func:`check_tlog`:
our reader and pymavlink). Disk failures: tests/data_safety_disk.py.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sim_bridge.serve_process import ServeProcess, child_env, link_urls, start_serve, stop_process
from tests.daemon_harness import daemon_command, serve_config
from tests.load_probe import longest_waits_s, runq_by_thread

LOSS_BUDGET_MS = 100.0
#: s before a kill whose CPU waits count as the load's term of the loss (> any loss seen)
LOAD_WINDOW_S = 0.5


# ----------------------------------------------------------------- tlog checks
@dataclass
class TlogCheck:
    n_bytes: int
    n_records: int  # read_tlog: framed records
    n_ok: int  # read_tlog: CRC-verified packets
    n_crc_errors: int
    n_truncated: int
    n_garbage_bytes: int
    n_bad_timestamps: int
    n_pymavlink: int  # messages pymavlink's mavutil parsed
    t_last_s: float | None  # UNIX s of the last whole record (read_tlog)
    t_last_pymavlink_s: float | None

    @property
    def parsed(self) -> bool:
        """At most one truncated final record, no CRC error or garbage, and pymavlink
        reads as many packets (its CRC check included)."""
        return (self.n_crc_errors == 0 and self.n_truncated <= 1 and self.n_garbage_bytes == 0
                and self.n_bad_timestamps == 0 and self.n_ok > 0
                and abs(self.n_pymavlink - self.n_ok) <= 1)


def check_tlog(path: Path) -> TlogCheck:
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    from companion.logs.reader import read_tlog

    st = read_tlog(path).stats
    m = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    n, t_last = 0, None
    while True:
        msg = m.recv_msg()
        if msg is None:
            break
        if msg.get_type() != "BAD_DATA":
            n += 1
            t_last = float(msg._timestamp)
    m.close()
    return TlogCheck(st.n_bytes, st.n_records, st.n_packets_ok, st.n_crc_errors, st.n_truncated,
                     st.n_garbage_bytes, st.n_bad_timestamps, n, st.t_last_s, t_last)


def statustexts(path: Path, src_component: int | None = None) -> list[str]:
    """STATUSTEXTs in a tlog, MAVLink 2 chunks (id, chunk_seq) joined."""
    from tests.daemon_harness import tlog_messages

    out: list[str] = []
    parts: dict[tuple[int, int], list[str]] = {}
    for m in tlog_messages(path, {"STATUSTEXT"}):
        if src_component is not None and m.get_srcComponent() != src_component:
            continue
        text = m.text if isinstance(m.text, str) else m.text.decode(errors="replace")
        if m.id == 0:
            out.append(text)
            continue
        key = (m.get_srcSystem(), m.id)
        parts.setdefault(key, []).append(text)
        if len(text) < 50:  # the last chunk
            out.append("".join(parts.pop(key)))
    out += ["".join(p) for p in parts.values()]
    return out


def setpoint_times(serve_tlog: Path) -> np.ndarray:
    """UNIX times of the SET_ATTITUDE_TARGETs the emulator received."""
    from tests.daemon_harness import tlog_messages

    return np.array([m._timestamp for m in tlog_messages(serve_tlog, {"SET_ATTITUDE_TARGET"})])


# ----------------------------------------------------------------- processes
@dataclass
class Session:
    serve: ServeProcess
    d_url: str
    tmp: Path
    serve_tlog: Path


@contextmanager
def emulator(tmp: Path, speed: float = 1.0) -> Iterator[Session]:
    """One `sim-bridge serve` (PX4 flavour, built-in scenario) for several daemon runs."""
    tmp.mkdir(parents=True, exist_ok=True)
    s_url, d_url = link_urls("px4")
    stlog = tmp / "serve.tlog"
    # COM_OBL_RC_ACT 5 (Hold), as docs/daemon.md asks: with PX4's default 0 a SIGKILLed
    # daemon leaves the vehicle in Position, which without RC lands it before the next run
    cfg = serve_config(tmp, "px4", extra={"autopilot": {"params": {
        "COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 5}}})
    serve = start_serve([str(cfg), "--autopilot", "px4", "--url", s_url,
                         "--speed", str(speed), "--mjpeg-port", "0", "--tlog", str(stlog),
                         "--truth-log", str(tmp / "truth.csv"), "--status",
                         str(tmp / "status.json")], cwd=tmp, ready_timeout_s=60.0)
    try:
        yield Session(serve, d_url, tmp, stlog)
    finally:
        serve.stop()


@dataclass
class Daemon:
    proc: subprocess.Popen[str]
    cwd: Path
    out: Path  # its stdout + stderr

    def text(self) -> str:
        return self.out.read_text(errors="replace")

    def wait_for(self, needle: str, timeout_s: float) -> float | None:
        """time.time() when ``needle`` appeared in its output (None: timeout or exit)."""
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            if needle in self.text():
                return time.time()
            if self.proc.poll() is not None:
                return time.time() if needle in self.text() else None
            time.sleep(0.05)
        return None

    def stop(self, timeout_s: float = 15.0) -> int:
        return stop_process(self.proc, timeout_s)

    def phase(self) -> str:
        """The phase after the last transition printed."""
        last = "WAIT_LINK"
        for line in self.text().splitlines():
            if line.startswith("companion: t=") and " -> " in line:
                last = line.split(" -> ", 1)[1].split(":", 1)[0].strip()
        return last


def start_daemon(s: Session, cwd: Path, tlog: str | Path, servo_s: float = 600.0,
                 daemon_set: tuple[str, ...] = (), wrap: list[str] | None = None) -> Daemon:
    cwd.mkdir(parents=True, exist_ok=True)
    cmd = daemon_command("px4", s.d_url, s.serve.camera_url, Path(tlog), servo_s,
                         daemon_set=daemon_set, out=cwd)
    out = cwd / "daemon.txt"
    with open(out, "w") as fh:
        p = subprocess.Popen([*(wrap or []), *cmd], stdout=fh, stderr=subprocess.STDOUT,
                             text=True, env=child_env(), cwd=cwd)
    return Daemon(p, cwd, out)


# ----------------------------------------------------------------- SIGKILL
@dataclass
class KillResult:
    run: int
    phase: str  # at the kill
    delay_s: float  # after the link came up
    loss_ms: float | None  # kill time - last whole record's timestamp
    loss_pymavlink_ms: float | None
    parsed: bool
    check: dict[str, Any]
    # the load's term: ms the daemon's threads on the record's path (the control loop that
    # writes it, the tlog thread that hands it to the kernel: the two that waited longest)
    # waited for a CPU in the last LOAD_WINDOW_S before the kill (kernel schedstat)
    load_ms: float = 0.0

    @property
    def ok(self) -> bool:
        """Within the requirement (the campaign's figure: no load term)."""
        return self.parsed and self.loss_ms is not None and self.loss_ms <= LOSS_BUDGET_MS

    @property
    def ok_under_load(self) -> bool:
        """Within the requirement plus the load's term (the suite on a busy machine)."""
        return self.parsed and self.loss_ms is not None and \
            self.loss_ms <= LOSS_BUDGET_MS + self.load_ms


def kill_run(s: Session, run: int, rng: random.Random, delay_s: tuple[float, float] =
             (0.5, 10.0)) -> KillResult:
    """Start a daemon in its own directory (its own session marker), SIGKILL it at a
    random moment ``delay_s`` after its link came up (pre-engage phases or servoing),
    and check its tlog."""
    cwd = s.tmp / f"kill{run:02d}"
    tlog = cwd / "companion.tlog"
    d = start_daemon(s, cwd, tlog)
    try:
        if d.wait_for("autopilot px4 sysid", 60.0) is None:
            raise RuntimeError(f"daemon {run} did not come up:\n{d.text()}")
        delay = rng.uniform(*delay_s)
        time.sleep(max(0.0, delay - LOAD_WINDOW_S))
        q0 = runq_by_thread(d.proc.pid)
        time.sleep(min(delay, LOAD_WINDOW_S))
        if d.proc.poll() is not None:
            raise RuntimeError(f"daemon {run} exited before the kill:\n{d.text()}")
        q1 = runq_by_thread(d.proc.pid)
        t_kill = time.time()
        d.proc.send_signal(signal.SIGKILL)
        d.proc.wait(10.0)
    finally:
        if d.proc.poll() is None:
            d.proc.kill()
            d.proc.wait()
    c = check_tlog(tlog)
    loss = None if c.t_last_s is None else 1e3 * (t_kill - c.t_last_s)
    loss_pm = None if c.t_last_pymavlink_s is None else 1e3 * (t_kill - c.t_last_pymavlink_s)
    return KillResult(run, d.phase(), delay, loss, loss_pm, c.parsed, asdict(c),
                      load_ms=1e3 * longest_waits_s(q0, q1, 2))


def restart_is_passive(s: Session, cwd: Path, watch_s: float = 8.0) -> tuple[bool, str]:
    """A daemon restarted with --engage in ``cwd`` (which holds the marker of a run
    killed while servoing) must come up passive: a warning, no SET_ATTITUDE_TARGET."""
    from tests.daemon_harness import tlog_messages

    tlog = cwd / "restart.tlog"
    d = start_daemon(s, cwd, tlog)
    try:
        d.wait_for("autopilot px4 sysid", 60.0)
        time.sleep(watch_s)
    finally:
        rc = d.stop()
    sent = [m for m in tlog_messages(tlog, {"SET_ATTITUDE_TARGET"})
            if m.get_srcComponent() == 191]
    text = d.text()
    ok = rc == 0 and not sent and "coming up passive" in text and "-> SERVO" not in text
    return ok, text
