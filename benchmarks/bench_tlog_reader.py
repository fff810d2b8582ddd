"""Fast tlog reader vs pymavlink's ``recv_match`` loop, on a ~100 MB synthetic tlog.

    .venv/bin/python benchmarks/bench_tlog_reader.py [--mb 100] [--pymavlink-mb 10]

The log is made once (and reused from /tmp) from a pool of packets encoded by pymavlink's
own ``ardupilotmega`` encoder (MAVLink 1 and 2, some signed, zero-truncated payloads),
with strictly increasing timestamps. pymavlink is timed on a prefix of the same log
(its rate does not depend on the file size); each measurement runs in a fresh process
so that its peak RSS (``resource.getrusage``) is its own.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import struct
import subprocess
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

# typical telemetry mix: (type, relative rate)
MIX = (
    ("ATTITUDE", 50), ("ATTITUDE_QUATERNION", 50), ("HIGHRES_IMU", 50), ("ATTITUDE_TARGET", 50),
    ("SET_ATTITUDE_TARGET", 50), ("LOCAL_POSITION_NED", 30), ("GLOBAL_POSITION_INT", 10),
    ("VFR_HUD", 10), ("SYS_STATUS", 2), ("GPS_RAW_INT", 5), ("RC_CHANNELS", 10),
    ("SERVO_OUTPUT_RAW", 10), ("HEARTBEAT", 1), ("TIMESYNC", 5), ("NAMED_VALUE_FLOAT", 5),
    ("DEBUG_VECT", 5), ("STATUSTEXT", 1), ("PARAM_VALUE", 1), ("COMMAND_LONG", 1),
    ("COMMAND_ACK", 1), ("BATTERY_STATUS", 1), ("SYSTEM_TIME", 1), ("AHRS2", 10),
)


def _pool(n: int, seed: int) -> list[bytes]:
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink.dialects.v20 import ardupilotmega as apm

    rng = np.random.default_rng(seed)
    names = [m for m, _ in MIX]
    p = np.array([w for _, w in MIX], dtype=float)
    p /= p.sum()
    plain = apm.MAVLink(None, srcSystem=1, srcComponent=1)
    signed = apm.MAVLink(None, srcSystem=1, srcComponent=191)
    signed.signing.secret_key = bytes(32)
    signed.signing.sign_outgoing = True
    out = []
    for _ in range(n):
        name = names[int(rng.choice(len(names), p=p))]
        cls = apm.mavlink_map[getattr(apm, f"MAVLINK_MSG_ID_{name}")]
        args = []
        alen = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
        for f, t in zip(cls.fieldnames, cls.fieldtypes, strict=True):
            k = alen[f]
            if t == "char":
                args.append(b"x" * int(rng.integers(0, k + 1)))
                continue
            vals = ([float(np.float32(v)) for v in rng.normal(0, 5, max(k, 1))]
                    if t in ("float", "double") else rng.integers(0, 100, max(k, 1)).tolist())
            args.append(vals if k else vals[0])
        msg = cls(*args)
        r = rng.random()
        if r < 0.1:
            pkt = msg.pack(signed)
            signed.seq = (signed.seq + 1) % 256
        else:
            pkt = msg.pack(plain, force_mavlink1=(r < 0.3 and msg.id < 256))
            plain.seq = (plain.seq + 1) % 256
        out.append(bytes(pkt))
    return out


def make_log(path: str, mb: float, seed: int = 0) -> None:
    pool = _pool(20_000, seed)
    rng = np.random.default_rng(seed + 1)
    target = int(mb * 1e6)
    parts, size = [], 0
    t_us = 1_700_000_000_000_000
    while size < target:
        idx = rng.integers(0, len(pool), 100_000)
        dts = rng.integers(100, 900, len(idx))
        for i, dt in zip(idx.tolist(), dts.tolist(), strict=True):
            t_us += dt
            rec = struct.pack(">Q", t_us) + pool[i]
            parts.append(rec)
            size += len(rec)
            if size >= target:
                break
    with open(path + ".part", "wb") as f:
        f.write(b"".join(parts))
    os.replace(path + ".part", path)


def make_damaged(src: str, dst: str, seed: int = 3) -> None:
    """``src`` with random garbage (1..300 bytes) inserted at one random offset per 10 kB
    (mid-record, like a noisy radio link) and one bit flipped per 10 kB."""
    with open(src, "rb") as f:
        data = np.frombuffer(f.read(), dtype=np.uint8).copy()
    rng = np.random.default_rng(seed)
    k = len(data) // 10_000
    flips = rng.choice(len(data) * 8, k, replace=False)
    np.bitwise_xor.at(data, flips // 8, (1 << (flips % 8)).astype(np.uint8))
    cuts = np.sort(rng.choice(len(data), k, replace=False))
    pieces = np.split(data, cuts)
    out = []
    for piece in pieces:
        out.append(piece.tobytes())
        out.append(rng.integers(0, 256, int(rng.integers(1, 301)), dtype=np.uint8).tobytes())
    with open(dst + ".part", "wb") as f:
        f.write(b"".join(out[:-1]))
    os.replace(dst + ".part", dst)


def _peak_rss_mb() -> float:
    """Peak RSS of this process: VmHWM (reset at exec), else getrusage's ru_maxrss."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run_one(kind: str, path: str) -> dict[str, float]:
    if kind == "pymavlink":
        os.environ["MAVLINK20"] = "1"
        from pymavlink import mavutil

        mavutil.set_dialect("ardupilotmega")
        t0, c0 = time.perf_counter(), time.process_time()
        conn = mavutil.mavlink_connection(path)
        n = 0
        while conn.recv_match() is not None:
            n += 1
        return {"n": n, "records": n, "s": time.perf_counter() - t0,
                "cpu_s": time.process_time() - c0, "rss_mb": _peak_rss_mb()}
    from companion.logs.reader import read_tlog

    t0, c0 = time.perf_counter(), time.process_time()
    if kind == "fast_all":
        d = read_tlog(path)
        n = d.stats.n_packets_ok
    elif kind == "fast_one":
        d = read_tlog(path, ["ATTITUDE"], verify_crc="requested")
        n = len(d["ATTITUDE"])
    elif kind == "fast_one_crc_all":
        d = read_tlog(path, ["ATTITUDE"])
        n = len(d["ATTITUDE"])
    else:
        raise ValueError(kind)
    return {"n": n, "records": d.stats.n_records, "s": time.perf_counter() - t0,
            "cpu_s": time.process_time() - c0, "rss_mb": _peak_rss_mb()}


def _damage_line(path: str) -> str:
    out = subprocess.run([sys.executable, __file__, "--stats", path], check=True,
                         capture_output=True, text=True).stdout
    return out.strip().splitlines()[-1]


def _child(kind: str, path: str) -> dict[str, float]:
    out = subprocess.run([sys.executable, __file__, "--one", kind, path], check=True,
                         capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--mb", type=float, default=100.0)
    ap.add_argument("--pymavlink-mb", type=float, default=10.0)
    ap.add_argument("--one", nargs=2, metavar=("KIND", "PATH"), help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.one:
        print(json.dumps(run_one(*a.one)))
        return
    big = f"/tmp/bench_tlog_{a.mb:g}MB.tlog"
    small = f"/tmp/bench_tlog_{a.pymavlink_mb:g}MB.tlog"
    for path, mb in ((big, a.mb), (small, a.pymavlink_mb)):
        if not os.path.exists(path):  # made in a child so this process stays small
            t0 = time.perf_counter()
            subprocess.run([sys.executable, __file__, "--make", path, str(mb)], check=True)
            print(f"made {path} in {time.perf_counter() - t0:.1f} s")
    print(f"log: {big} ({os.path.getsize(big) / 1e6:.1f} MB); machine load "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (CPU-time ratios are steadier)")
    pm = _child("pymavlink", small)
    pm_wall, pm_cpu = pm["n"] / pm["s"], pm["n"] / pm["cpu_s"]
    print(f"pymavlink recv_match loop ({a.pymavlink_mb:g} MB log of the same mix): {pm['n']:,} msgs"
          f" in {pm['s']:.2f} s wall / {pm['cpu_s']:.2f} s CPU = {pm_wall:,.0f} msg/s wall, "
          f"{pm_cpu:,.0f} msg/s CPU; peak RSS {pm['rss_mb']:.0f} MB")
    for kind, label in (("fast_all", "fast reader, all types, CRC of all"),
                        ("fast_one", "fast reader, ATTITUDE only, CRC of ATTITUDE"),
                        ("fast_one_crc_all", "fast reader, ATTITUDE only, CRC of all")):
        r = _child(kind, big)
        wall, cpu = r["records"] / r["s"], r["records"] / r["cpu_s"]
        print(f"{label}: {r['records']:,} records framed, {r['n']:,} decoded, in {r['s']:.2f} s "
              f"wall / {r['cpu_s']:.2f} s CPU = {wall:,.0f} msg/s wall ({wall / pm_wall:.1f}x "
              f"pymavlink), {cpu:,.0f} msg/s CPU ({cpu / pm_cpu:.1f}x); "
              f"peak RSS {r['rss_mb']:.0f} MB")
    damaged = big.replace(".tlog", "_damaged.tlog")
    if not os.path.exists(damaged):
        subprocess.run([sys.executable, __file__, "--damage", big, damaged], check=True)
    r = _child("fast_all", damaged)
    wall = r["records"] / r["s"]
    print(f"damaged copy (garbage at one random offset and one bit flip per 10 kB): "
          f"{r['records']:,} records, {r['n']:,} decoded, in {r['s']:.2f} s wall = "
          f"{wall:,.0f} msg/s ({wall / pm_wall:.1f}x clean pymavlink); {_damage_line(damaged)}")
    r = _child("fast_one", small)
    print(f"bounded memory: ATTITUDE only on the {a.pymavlink_mb:g} MB log peaks at "
          f"{r['rss_mb']:.0f} MB RSS (vs the {a.mb:g} MB log above); the file is read in "
          "8 MB chunks, memory grows only with the decoded columns")


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "--make":
        make_log(sys.argv[2], float(sys.argv[3]))
    elif len(sys.argv) == 4 and sys.argv[1] == "--damage":
        make_damaged(sys.argv[2], sys.argv[3])
    elif len(sys.argv) == 3 and sys.argv[1] == "--stats":
        from companion.logs.reader import read_tlog

        st = read_tlog(sys.argv[2], ["HEARTBEAT"]).stats
        print(f"counted {st.n_crc_errors:,} CRC errors, {st.n_garbage_bytes:,} garbage bytes, "
              f"{st.n_resyncs:,} resyncs, {st.n_bad_timestamps:,} bad timestamps")
    else:
        main()
