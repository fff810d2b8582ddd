"""TlogWriter: files pymavlink reads back exactly; durability under SIGKILL; write errors
(disk full, file size limit, unopenable paths) raise TlogWriteError. Real files, real
processes, real kernel errors (/dev/full, RLIMIT_FSIZE)."""

from __future__ import annotations

import errno
import json
import os
import signal
import struct
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from companion.logs.reader import iter_tlog_packets, read_tlog
from companion.logs.tlog import FsyncPolicy, TlogWriteError, TlogWriter, packet_length
from tests.load_probe import runq_s
from tests.tlog_synth import make_records, pymavlink_messages

ROOT = Path(__file__).resolve().parents[1]


def _child(code: str, *args: str, **kw: object) -> subprocess.Popen[str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen([sys.executable, "-c", textwrap.dedent(code), *args], cwd=ROOT,
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            **kw)


@pytest.mark.parametrize("fsync", list(FsyncPolicy))
def test_roundtrip_through_pymavlink(tmp_path: Path, fsync: FsyncPolicy) -> None:
    recs = make_records(3000, seed=2)
    path = tmp_path / "w.tlog"
    with TlogWriter(path, fsync=fsync, flush_bytes=4096) as w:
        for r in recs:
            w.write(r.packet, r.ts_us)
    assert w.closed and w.n_records == len(recs) and w.n_records_lost == 0
    assert [(p.timestamp_us, p.packet) for p in iter_tlog_packets(path)] == [
        (r.ts_us, r.packet) for r in recs]
    ref = pymavlink_messages(path)  # what MAVProxy / MAVExplorer see
    got = sorted((round(m._timestamp * 1e6), bytes(m.get_msgbuf())) for v in ref.values()
                 for m in v)
    assert got == sorted((r.ts_us, r.packet) for r in recs)
    assert read_tlog(path).stats.n_packets_ok == sum(r.name is not None for r in recs)


def test_append_truncate_clock_and_bad_input(tmp_path: Path) -> None:
    recs = make_records(20, seed=4)
    path = tmp_path / "a.tlog"
    with TlogWriter(path, clock_s=lambda: 1_700_000_000.25) as w:
        for r in recs[:10]:
            w.write(r.packet)
    with TlogWriter(path) as w:  # append (default): a second session
        for r in recs[10:]:
            w.write(r.packet, r.ts_us)
    pk = list(iter_tlog_packets(path))
    assert [p.packet for p in pk] == [r.packet for r in recs]
    assert {p.timestamp_us for p in pk[:10]} == {1_700_000_000_250_000}
    with TlogWriter(path, append=False) as w:
        w.write(recs[0].packet, recs[0].ts_us)
    assert path.stat().st_size == 8 + len(recs[0].packet)
    w = TlogWriter(path, background_flush=False)
    with pytest.raises(ValueError, match="first byte 0x55"):
        w.write(b"\x55" + recs[0].packet[1:], 1)
    with pytest.raises(ValueError, match="header says"):
        w.write(recs[0].packet[:-1], 1)
    with pytest.raises(ValueError, match="timestamp_us"):
        w.write(recs[0].packet, -1)
    w.close()
    w.close()  # idempotent
    with pytest.raises(ValueError, match="closed"):
        w.write(recs[0].packet, 1)
    assert packet_length(recs[0].packet) == len(recs[0].packet)
    with pytest.raises(RuntimeError, match="boom"), TlogWriter(tmp_path / "x.tlog") as w2:
        w2.write(recs[1].packet, 5)
        raise RuntimeError("boom")
    assert w2.closed and (tmp_path / "x.tlog").stat().st_size == 8 + len(recs[1].packet)


def test_records_reach_the_kernel_within_the_flush_budget(tmp_path: Path) -> None:
    """Requirement: a record reaches the kernel within 2 flush intervals (0.2 s; median
    within 1). Two threads stand between write() and what we see: the flusher and this
    poll loop. On a loaded machine each can wait for a CPU; the kernel counts that wait
    per thread (schedstat), and the wait of both during each record's window is added:
    the load's term, 0 on an idle machine, never a constant."""
    pkt = make_records(1, seed=1)[0].packet
    path = tmp_path / "lat.tlog"
    lat, load = [], []
    pid, me = os.getpid(), threading.get_native_id()
    with TlogWriter(path, flush_interval_s=0.1, flush_bytes=1 << 20) as w:
        assert w._thread is not None and w._thread.native_id is not None
        fl = w._thread.native_id

        def waited() -> float:
            return runq_s(pid, me) + runq_s(pid, fl)

        for k in range(15):
            size = path.stat().st_size
            q0 = waited()
            t0 = time.monotonic()
            w.write(pkt, 1_700_000_000_000_000 + k)
            while path.stat().st_size == size:
                time.sleep(0.002)
            lat.append(time.monotonic() - t0)
            load.append(waited() - q0)
            time.sleep(0.03 * (k % 4))
    print(f"write -> kernel latency: median {np.median(lat) * 1e3:.0f} ms, "
          f"max {max(lat) * 1e3:.0f} ms; waiting for a CPU: max {max(load) * 1e3:.0f} ms")
    over = [(round(x, 3), round(y, 3)) for x, y in zip(lat, load, strict=True) if x >= 0.2 + y]
    assert not over, over
    assert np.median(np.array(lat) - np.array(load)) < 0.1


def test_sigkill_loses_at_most_the_flush_budget(tmp_path: Path) -> None:
    """The child notes in a shared memory map (which survives SIGKILL) the timestamp of
    the last record it handed to write(); what reached the file is compared with that."""
    path, handed = tmp_path / "kill.tlog", tmp_path / "handed.bin"
    handed.write_bytes(bytes(8))
    proc = _child("""
        import mmap, struct, sys, time
        from companion.logs.tlog import TlogWriter
        from tests.tlog_synth import make_records
        pkts = [r.packet for r in make_records(200, seed=9)]
        with open(sys.argv[2], "r+b") as f:
            mm = mmap.mmap(f.fileno(), 8)
        w = TlogWriter(sys.argv[1], flush_interval_s=0.1, flush_bytes=1 << 20)
        k = 0
        while True:
            ts = int(time.time() * 1e6)
            w.write(pkts[k % 200], ts)
            mm[:8] = struct.pack("<Q", ts)
            if k == 100:
                print("running", flush=True)
            k += 1
            time.sleep(0.001)
        """, str(path), str(handed))
    assert proc.stdout is not None and proc.stdout.readline().strip() == "running"
    time.sleep(0.7)
    t_kill = time.time()
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    st = read_tlog(path).stats
    assert st.n_packets_ok > 300
    assert st.n_truncated == st.n_crc_errors == st.n_garbage_bytes == 0
    last_handed_s = struct.unpack("<Q", handed.read_bytes())[0] * 1e-6
    lost_s = last_handed_s - st.t_last_s
    print(f"SIGKILL: {st.n_packets_ok} records on disk; newest is {lost_s * 1e3:.0f} ms older "
          f"than the last one handed to write() ({(t_kill - last_handed_s) * 1e3:.0f} ms "
          "before the kill)")
    assert 0 <= lost_s < 0.1 + 0.02


def test_disk_full_raises_tlog_write_error() -> None:
    pkt = make_records(1, seed=1)[0].packet
    w = TlogWriter("/dev/full", background_flush=False, fsync=FsyncPolicy.NEVER)
    for k in range(5):
        w.write(pkt, 1_700_000_000_000_000 + k)
    with pytest.raises(TlogWriteError) as ei:
        w.flush()
    err = ei.value
    assert err.errno == errno.ENOSPC and err.records_lost == 5 and isinstance(err, OSError)
    assert "/dev/full" in str(err) and "5 record(s) lost" in str(err)
    assert w.n_records_lost == 5 and w.n_records == 0
    w.close()
    # with the background flusher the error surfaces at the next call
    w = TlogWriter("/dev/full", flush_interval_s=0.05, fsync=FsyncPolicy.NEVER)
    w.write(pkt, 1)
    time.sleep(0.3)
    with pytest.raises(TlogWriteError, match="No space left"):
        w.write(pkt, 2)
    w.close()


def test_file_size_limit_cuts_back_to_whole_records(tmp_path: Path) -> None:
    """RLIMIT_FSIZE makes the kernel refuse bytes past the limit (EFBIG) in the middle of a
    flush, like a filling disk. The file must end on a record boundary."""
    path = tmp_path / "limit.tlog"
    proc = _child("""
        import json, resource, signal, sys
        from companion.logs.tlog import TlogWriteError, TlogWriter
        from tests.tlog_synth import make_records
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (10_000, 10_000))
        recs = make_records(400, seed=6)
        w = TlogWriter(sys.argv[1], background_flush=False, flush_bytes=3000)
        errors = []
        for r in recs:
            try:
                w.write(r.packet, r.ts_us)
            except TlogWriteError as e:
                errors.append((e.errno, e.records_lost))
        try:
            w.close()
        except TlogWriteError as e:
            errors.append((e.errno, e.records_lost))
        print(json.dumps({"ok": w.n_records, "lost": w.n_records_lost, "errors": errors}))
        """, str(path))
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    res = json.loads(out.strip().splitlines()[-1])
    assert res["errors"] and all(e == errno.EFBIG for e, _ in res["errors"])
    assert res["ok"] + res["lost"] == 400 and sum(n for _, n in res["errors"]) == res["lost"]
    st = read_tlog(path).stats
    assert path.stat().st_size <= 10_000
    assert st.n_records == res["ok"] and st.n_truncated == st.n_garbage_bytes == 0
    # what is in the file is every record the writer reported written, in order (the ones
    # lost with a failed flush are missing: later flushes retry and may fit)
    recs = make_records(400, seed=6)
    got = [(p.timestamp_us, p.packet) for p in iter_tlog_packets(path)]
    want = [(r.ts_us, r.packet) for r in recs]
    assert len(got) == res["ok"] and sorted(got) == got and set(got) <= set(want)


def test_unopenable_paths_raise_tlog_write_error(tmp_path: Path) -> None:
    with pytest.raises(TlogWriteError) as ei:
        TlogWriter(tmp_path / "no" / "such" / "dir.tlog")
    assert ei.value.errno == errno.ENOENT
    with pytest.raises(TlogWriteError) as ei:
        TlogWriter(tmp_path)
    assert ei.value.errno == errno.EISDIR
    with pytest.raises(ValueError, match="flush_interval_s"):
        TlogWriter(tmp_path / "ok.tlog", flush_interval_s=0)
