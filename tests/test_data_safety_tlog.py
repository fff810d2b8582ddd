"""The daemon's tlog path under disk failures (companion/logs/tlog_queue.py AsyncTlog over
companion/logs/tlog.py TlogWriter): the caller never waits on and never sees a disk
error; problems come back as one-line warnings naming the file and the cause; logging
resumes when the disk does; every record is either written or counted lost."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from companion.logs.reader import read_tlog
from companion.logs.tlog import FsyncPolicy, TlogWriteError, TlogWriter
from companion.logs.tlog_queue import AsyncTlog, describe_os_error
from tests.tlog_synth import make_records

ROOT = Path(__file__).resolve().parents[1]
T0_US = 1_700_000_000_000_000


def _wait(cond: Any, timeout_s: float = 5.0) -> bool:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if cond():
            return True
        time.sleep(0.01)
    return False


def _feed(q: AsyncTlog, n: int, period_s: float = 0.002) -> float:
    """Write n records at ~1/period_s Hz; returns the longest write() call."""
    pkts = [r.packet for r in make_records(16, seed=3)]
    worst = 0.0
    for k in range(n):
        t = time.perf_counter()
        q.write(pkts[k % len(pkts)], T0_US + k)
        worst = max(worst, time.perf_counter() - t)
        time.sleep(period_s)
    return worst


def test_disk_full_is_a_warning_and_every_record_is_accounted_for() -> None:
    said: list[str] = []
    q = AsyncTlog.open("/dev/full", on_problem=lambda s: said.append(s) or True,
                       append=False, flush_interval_s=0.05, fsync=FsyncPolicy.NEVER)
    worst = _feed(q, 300)
    assert _wait(lambda: q.n_errors > 0)
    _feed(q, 5)  # a write on the caller's thread delivers the pending warning
    assert said and said[0] == ("tlog /dev/full: No space left on device (ENOSPC): "
                                "flight-log records are being dropped, control continues")
    left = q.close()
    assert worst < 0.05  # the caller never waits on the disk
    w = q.writer
    assert w is not None and w.n_records == 0 and w.n_records_lost == 305
    assert q.records_lost == 305
    assert any("305 records lost in all" in s for s in left), left


def test_unopenable_path_is_a_warning_and_the_open_is_retried(tmp_path: Path) -> None:
    blocker = tmp_path / "logs"
    blocker.write_text("a file where the log directory should be")
    path = blocker / "companion.tlog"
    said: list[str] = []
    q = AsyncTlog(opener=lambda: TlogWriter(path, append=False, flush_interval_s=0.05),
                  path=str(path), on_problem=lambda s: said.append(s) or True,
                  retry_open_s=0.2)
    _feed(q, 50)
    assert said == [f"tlog {path} cannot be opened: Not a directory (ENOTDIR); flying "
                    "without a flight log (retrying every 0.2 s), control continues"]
    blocker.unlink()
    blocker.mkdir()  # the directory appears: the next retry opens the file
    assert _wait(lambda: q.writer is not None)
    _feed(q, 50)
    q.close()
    assert any("opened at last; 50 records before it were lost" in s for s in said), said
    assert read_tlog(path).stats.n_packets_ok == 50


class _FlakyWriter:
    """Fails (ENOSPC) while ``failing`` is set, else accepts; blocks while ``stall``."""

    def __init__(self) -> None:
        self.path = "/fake/c.tlog"
        self.failing = threading.Event()
        self.stall = threading.Event()
        self.n_records = 0
        self.n_records_lost = 0

    def write(self, packet: bytes, ts: int) -> None:
        while self.stall.is_set():
            time.sleep(0.01)
        if self.failing.is_set():
            self.n_records_lost += 1
            raise TlogWriteError(self.path, OSError(28, os.strerror(28)), 1)
        self.n_records += 1

    def close(self) -> None:
        pass


def test_recovery_reminders_and_a_hook_held_back_until_the_link_is_up() -> None:
    w = _FlakyWriter()
    said: list[str] = []
    up = threading.Event()

    def hook(s: str) -> bool:
        if not up.is_set():
            return False  # kept for later, as the daemon does before the link is up
        said.append(s)
        return True

    clock = [0.0]
    q = AsyncTlog(w, on_problem=hook, report_every_s=10.0,  # type: ignore[arg-type]
                  clock_s=lambda: clock[0])
    w.failing.set()
    _feed(q, 20)
    clock[0] = 11.0  # a reminder while it lasts
    _feed(q, 20)
    assert _wait(lambda: w.n_records_lost == 40) and len(q._problems) == 2 and said == []
    up.set()
    w.failing.clear()
    clock[0] = 13.0  # > 1 s after the last error, and a record got through
    _feed(q, 20)
    assert _wait(lambda: len(q._problems) >= 1 or len(said) >= 3)
    _feed(q, 2)
    q.close()
    assert said[0] == ("tlog /fake/c.tlog: No space left on device (ENOSPC): flight-log "
                       "records are being dropped, control continues")
    assert said[1].startswith("tlog /fake/c.tlog still failing (No space left on device "
                              "(ENOSPC)): ")
    assert said[2].startswith("tlog /fake/c.tlog writing again; 40 records lost")


def test_stalled_disk_never_blocks_the_caller_nor_close() -> None:
    w = _FlakyWriter()
    w.stall.set()
    said: list[str] = []

    def hook(s: str) -> bool:
        said.append(s)
        raise RuntimeError("a broken report hook must not reach the caller")

    q = AsyncTlog(w, max_queued=100, on_problem=hook,  # type: ignore[arg-type]
                  close_timeout_s=0.3)
    worst = _feed(q, 300, period_s=0.0005)
    assert worst < 0.05 and q.dropped >= 190
    assert said and "does not keep up (100 records queued)" in said[0]
    t = time.monotonic()
    left = q.close()
    assert time.monotonic() - t < 1.0
    assert left and "did not take the last records within 0.3 s" in left[-1]
    w.stall.clear()


def test_describe_os_error() -> None:
    e = TlogWriteError("/x", OSError(30, os.strerror(30)), 0)
    assert describe_os_error(e) == "Read-only file system (EROFS)"
    assert describe_os_error(OSError(5, "Input/output error")) == "Input/output error (EIO)"


def test_background_flush_error_drops_and_counts_the_next_record() -> None:
    pkt = make_records(1, seed=1)[0].packet
    w = TlogWriter("/dev/full", flush_interval_s=0.05, fsync=FsyncPolicy.NEVER)
    w.write(pkt, 1)
    assert _wait(lambda: w.n_records_lost == 1)
    with pytest.raises(TlogWriteError):
        w.write(pkt, 2)
    assert w.n_records_lost == 2 and w.n_records == 0
    w.close()


def test_truncate_mode_cuts_a_partial_record_without_leaving_a_hole(tmp_path: Path) -> None:
    """append=False (the daemon's mode): after a short write the file is cut back to the
    last whole record and the offset moved back, so records written once the disk has
    room again follow without a hole (found by the disk-full loopback flight)."""
    path = tmp_path / "t.tlog"
    code = """
        import json, resource, signal, sys
        from companion.logs.tlog import TlogWriteError, TlogWriter
        from tests.tlog_synth import make_records
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (10_000, resource.RLIM_INFINITY))
        recs = make_records(400, seed=6)
        w = TlogWriter(sys.argv[1], append=False, background_flush=False, flush_bytes=3000)
        errors = 0
        for k, r in enumerate(recs):
            if k == 300:  # the disk has room again
                resource.setrlimit(resource.RLIMIT_FSIZE, (resource.RLIM_INFINITY,) * 2)
            try:
                w.write(r.packet, r.ts_us)
            except TlogWriteError:
                errors += 1
        w.close()
        print(json.dumps({"ok": w.n_records, "lost": w.n_records_lost, "errors": errors}))
        """
    import textwrap

    p = subprocess.run([sys.executable, "-c", textwrap.dedent(code), str(path)], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout.strip().splitlines()[-1])
    assert res["errors"] > 0 and res["ok"] + res["lost"] == 400
    st = read_tlog(path).stats
    assert st.n_records == res["ok"] and st.n_garbage_bytes == 0 and st.n_truncated == 0
