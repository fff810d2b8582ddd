"""Disk failures under the daemon's tlog, in loopback flights: the daemon runs in a private
mount namespace (``unshare -m``, as root, or in a user namespace) holding a file system at
``DIR``; the test reaches into it through ``/proc/PID/root/DIR`` (filling it, copying the
tlog). Kinds (:func:`disk_wrapper`):

- ``tmpfs``: a small tmpfs; :func:`fill` makes it full mid-flight (ENOSPC); deleting the
  filler gives the space back;
- ``tmpfs_ro``: a tmpfs mounted read-only before the daemon starts (EROFS at open);
- ``ext4``: an ext4 file system (``errors=remount-ro``) on a loop device whose backing
  file lives on a small tmpfs (:func:`backing_dir`): filling that tmpfs makes the loop
  device fail its writes, ext4 aborts its journal and turns read-only, as on a dying SD
  card (EIO, then EROFS on every write). A remount read-only is no way to do this: the
  kernel refuses it (EBUSY) while the daemon holds the tlog open for writing. Needs root
  and loop devices; the mount, and with it the loop device (autoclear), goes away with
  the daemon's namespace;
- ``dev_full``: no namespace, the tlog is ``/dev/full`` (every write ENOSPC).

:func:`disk_at_start` and :func:`disk_midflight` fly with one of them and measure what
the brief asks: the warning, its STATUSTEXT, the setpoint stream as the emulator received
it, and (mid-flight) convergence by the emulator's ground truth.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tests.daemon_harness import XI_STAR, read_truth
from tests.data_safety_harness import (
    Daemon,
    Session,
    check_tlog,
    emulator,
    setpoint_times,
    start_daemon,
    statustexts,
)
from tests.load_probe import longest_waits_s, runq_by_thread


def mounts_available() -> bool:
    """Can we mount a tmpfs in a private mount namespace?"""
    if shutil.which("unshare") is None:
        return False
    p = subprocess.run([*_unshare(), "sh", "-c", "mount -t tmpfs -o size=64k tmpfs /mnt"],
                       capture_output=True, timeout=20)
    return p.returncode == 0


def loop_available() -> bool:
    """Loop devices and mkfs.ext4 (for the ``ext4`` kind), as root."""
    return os.geteuid() == 0 and os.path.exists("/dev/loop-control") and \
        shutil.which("mkfs.ext4") is not None and mounts_available()


def _unshare() -> list[str]:
    return ["unshare", "-m", "--propagation", "private"] if os.geteuid() == 0 else \
        ["unshare", "-r", "-m", "--propagation", "private"]


def disk_wrapper(kind: str, mnt: Path, size: str = "4m") -> list[str]:
    """The command prefix that runs the daemon with a ``kind`` file system at ``mnt``."""
    mnt.mkdir(parents=True, exist_ok=True)
    if kind == "tmpfs":
        script = f'mount -t tmpfs -o size={size} tmpfs "$0"'
    elif kind == "tmpfs_ro":
        script = 'mount -t tmpfs -o ro,size=64k tmpfs "$0"'
    elif kind == "ext4":
        back = backing_dir(mnt)
        back.mkdir(exist_ok=True)
        script = (f'mount -t tmpfs -o size={size} tmpfs "{back}" && truncate -s 64M '
                  f'"{back}/img" && mkfs.ext4 -q -F "{back}/img" && mount -o '
                  f'loop,errors=remount-ro,commit=1 "{back}/img" "$0"')
    else:
        raise ValueError(f"unknown disk kind {kind!r}")
    return [*_unshare(), "sh", "-c", script + ' && exec "$@"', str(mnt)]


def inside(d: Daemon, path: Path) -> Path:
    """``path`` as the daemon's mount namespace sees it."""
    return Path(f"/proc/{d.proc.pid}/root{path.resolve()}")


def fill(d: Daemon, directory: Path) -> Path:
    """Fill the daemon's file system at ``directory`` (ENOSPC); returns the filler."""
    f = inside(d, directory) / "filler"
    fd = os.open(f, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    block = b"\1" * (1 << 16)
    try:
        while True:
            os.write(fd, block)
    except OSError:
        pass
    finally:
        os.close(fd)
    return f


def backing_dir(mnt: Path) -> Path:
    """The tmpfs holding the ``ext4`` kind's image (fill it to fail the device)."""
    return mnt.parent / f"{mnt.name}.back"


#: the requirement: setpoints go on at >= 45 of the 50 Hz, no gap over 0.25 s, through
#: a disk failure
SP_RATE_MIN_HZ = 45.0
SP_GAP_MAX_S = 0.25
TICK_HZ = 50.0


class _Load:
    """Run-queue snapshots of the setpoint path (:attr:`DiskResult.load_s`)."""

    def __init__(self, d: Daemon, s: Session) -> None:
        self.pids = (d.proc.pid, s.serve.proc.pid)
        self.t0 = self._snap()

    def _snap(self) -> tuple[dict[int, float], dict[int, float]]:
        return runq_by_thread(self.pids[0]), runq_by_thread(self.pids[1])

    def since(self) -> float:
        (d0, e0), (d1, e1) = self.t0, self._snap()
        return longest_waits_s(d0, d1, 2) + longest_waits_s(e0, e1, 1)


@dataclass
class DiskResult:
    kind: str
    rc: int
    warnings: list[str]  # the daemon's "warning: tlog ..." lines
    statustexts: list[str]  # our STATUSTEXTs about the tlog, as the emulator received them
    sp_window_s: float  # the setpoint window checked (around the failure / after engage)
    sp_rate_hz: float
    sp_max_gap_s: float
    err_end_m: float | None = None  # max |xi - xi*| over the last 2 s in OFFBOARD
    t_fail_s: float | None = None  # UNIX time the disk failed (mid-flight)
    t_back_s: float | None = None  # ... and got space again (tmpfs)
    tlog: dict[str, Any] | None = None  # check_tlog of what the daemon wrote
    # the load's term (kernel schedstat, tests.load_probe): s the setpoint path waited for
    # a CPU over the window: the daemon's two longest-waiting threads (the link reader and
    # the loop that answers it) and the emulator's longest (it sends ATTITUDE, logs the
    # setpoints); 0 on an idle machine. A tlog write that blocks the loop is a sleep, not
    # a run-queue wait: it is not in this term
    load_s: float = 0.0
    stdout: str = field(default="", repr=False)

    def rate_ok(self, under_load: bool = True) -> bool:
        """The requirement (>= SP_RATE_MIN_HZ setpoints per s, no gap over SP_GAP_MAX_S)
        less, ``under_load``, what the load's term explains: each second waited costs at
        most TICK_HZ ticks, and a gap at most that wait (the campaign's figure: without)."""
        w = self.load_s if under_load else 0.0
        return (self.sp_rate_hz > SP_RATE_MIN_HZ - TICK_HZ * w / self.sp_window_s
                and self.sp_max_gap_s < SP_GAP_MAX_S + w)

    def summary(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("stdout")
        return d


def _result(kind: str, d: Daemon, rc: int, s: Session, tlog_path: Path, t0: float,
            t1: float, **kw: Any) -> DiskResult:
    sp = setpoint_times(s.serve_tlog)
    w = sp[(sp > t0) & (sp < t1)]
    gap = float(np.diff(w).max()) if len(w) > 1 else float("inf")
    text = d.text()
    name = f"warning: tlog {tlog_path}"  # this run's (the emulator's tlog has every run's)
    warns = [x for x in text.splitlines() if name in x]
    sts = [x for x in statustexts(s.serve_tlog, 191) if name in x]
    return DiskResult(kind, rc, warns, sts, t1 - t0, len(w) / (t1 - t0), gap, stdout=text,
                      **kw)


def disk_at_start(s: Session, kind: str, watch_s: float = 3.0) -> DiskResult:
    """A daemon whose tlog cannot be written from the start (``tmpfs_ro``: EROFS at
    open; ``dev_full``: ENOSPC at every write) engages and servoes ``watch_s``."""
    mnt = s.tmp / f"{kind}_disk"
    wrap = None if kind == "dev_full" else disk_wrapper(kind, mnt)
    tlog = Path("/dev/full") if kind == "dev_full" else mnt / "companion.tlog"
    d = start_daemon(s, s.tmp / f"{kind}_run", tlog, wrap=wrap)
    try:
        t_servo = d.wait_for("-> SERVO", 60.0)
        if t_servo is None:
            raise RuntimeError(f"{kind}: never servoed:\n{d.text()}")
        time.sleep(max(0.0, t_servo + 0.5 - time.time()))
        load = _Load(d, s)
        time.sleep(max(0.0, t_servo + watch_s - time.time()))
        load_s = load.since()
    finally:
        rc = d.stop()
    return _result(kind, d, rc, s, tlog, t_servo + 0.5, t_servo + watch_s, load_s=load_s)


def disk_midflight(tmp: Path, kind: str, servo_s: float = 20.0, fail_after_s: float = 3.0,
                   hold_s: float = 4.0) -> DiskResult:
    """A fresh emulator and a daemon servoing ``servo_s`` whose disk fails
    ``fail_after_s`` into the servo phase (``tmpfs``: full, given back after ``hold_s``;
    ``ext4``: read-only for good)."""
    with emulator(tmp) as s:
        mnt = tmp / "disk"
        wrap = disk_wrapper(kind, mnt, "4m" if kind == "tmpfs" else "16m")
        d = start_daemon(s, tmp / "run", mnt / "companion.tlog", servo_s=servo_s, wrap=wrap)
        copy = tmp / "companion.tlog"
        try:
            t_servo = d.wait_for("-> SERVO", 60.0)
            if t_servo is None:
                raise RuntimeError(f"{kind}: never servoed:\n{d.text()}")
            time.sleep(max(0.0, fail_after_s - 1.0))
            load = _Load(d, s)  # the window checked: 1 s before the failure ..
            time.sleep(min(1.0, fail_after_s))
            t_fail = time.time()
            filler = fill(d, mnt if kind == "tmpfs" else backing_dir(mnt))
            d.wait_for("warning: tlog", 5.0)
            time.sleep(hold_s)
            t_end = time.time()
            t_back: float | None = None
            if kind == "tmpfs":
                t_back = t_end
                filler.unlink()  # space again: logging resumes by itself
                d.wait_for("writing again", 5.0)
            time.sleep(max(0.0, t_end + 1.0 - time.time()))
            load_s = load.since()  # .. 1 s after it ended (or later: a looser term)
            if d.wait_for("-> DONE", servo_s + 20.0) is not None:
                with contextlib.suppress(OSError):  # it may have exited meanwhile
                    copy.write_bytes(inside(d, mnt / "companion.tlog").read_bytes())
            d.proc.wait(20.0)
        finally:
            rc = d.stop()
    truth, modes = read_truth(tmp / "truth.csv")
    ctl = np.array([m == "OFFBOARD" for m in modes])
    err = None
    if ctl.any():
        t = truth["t_s"]
        pos = np.stack([truth["x_m"], truth["y_m"], truth["z_m"]], axis=1)
        last = ctl & (t >= t[ctl][-1] - 2.0)
        err = float(np.linalg.norm(pos - XI_STAR, axis=1)[last].max())
    chk = asdict(check_tlog(copy)) if copy.exists() else None
    return _result(kind, d, rc, s, mnt / "companion.tlog", t_fail - 1.0, t_end + 1.0,
                   err_end_m=err, tlog=chk,
                   t_fail_s=t_fail, t_back_s=t_back, load_s=load_s)
