"""`companion analyze` on a 1-hour flight log: prints the time of each stage.

The log is the 14 s daemon flight of tests/analyze_synth (autopilot HEARTBEAT and
ATTITUDE at 50 Hz, the daemon's SET_ATTITUDE_TARGET, the `ibvs` DEBUG_FLOAT_ARRAY and
NAMED_VALUE_FLOATs at 50 Hz, transitions) repeated back to back for 3600 s of log time
(timestamps shifted, packets as they are), plus, if present, the real ArduCopter log
/work/shared/data/dronekit_flight.tlog (23 min) repeated to one hour.

    .venv/bin/python benchmarks/bench_analyze.py [--keep DIR]
"""

from __future__ import annotations

import argparse
import resource
import struct
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from companion.logs.analyze_load import analyze_log
from companion.logs.report import parse_csv_spec, write_report
from tests import analyze_synth as syn

HOUR_S = 3600.0
DRONEKIT = Path(__file__).resolve().parents[2] / "shared" / "data" / "dronekit_flight.tlog"


def _records(data: bytes) -> list[tuple[int, bytes]]:
    """Split a clean tlog (no damage) into (timestamp_us, packet)."""
    out, i = [], 0
    while i + 10 <= len(data):
        ts = struct.unpack(">Q", data[i:i + 8])[0]
        magic, plen = data[i + 8], data[i + 9]
        n = (10 + plen + 2 + (13 if data[i + 10] & 1 else 0)) if magic == 0xFD else 6 + plen + 2
        if i + 8 + n > len(data):
            break
        out.append((ts, data[i + 8:i + 8 + n]))
        i += 8 + n
    return out


def tile(src: bytes, period_s: float, path: Path, total_s: float = HOUR_S) -> None:
    recs = _records(src)
    t0 = recs[0][0]
    chunk = [(ts - t0, pkt) for ts, pkt in recs]
    k = 0
    with open(path, "wb") as f:
        while k * period_s < total_s:
            base = t0 + round(k * period_s * 1e6)
            f.write(b"".join(struct.pack(">Q", base + dt) + pkt for dt, pkt in chunk))
            k += 1


def bench(path: Path, out: Path, label: str) -> None:
    size = path.stat().st_size
    t = time.perf_counter()
    a = analyze_log(path)
    t_an = time.perf_counter() - t
    t = time.perf_counter()
    write_report(a, str(out), want_json=True, csv_specs=(parse_csv_spec("ATTITUDE"),))
    t_rep = time.perf_counter() - t
    s = a.summary
    print(f"{label}: {size / 1e6:.1f} MB, {s.n_messages} messages, {s.duration_s:.0f} s of log: "
          f"analyze {t_an:.2f} s ({s.n_messages / t_an / 1e6:.2f} M msg/s), "
          f"report (plots + HTML + JSON + ATTITUDE.csv) {t_rep:.2f} s, "
          f"total {t_an + t_rep:.2f} s")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--keep", default=None, help="write logs and reports here")
    args = ap.parse_args()
    root = Path(args.keep or tempfile.mkdtemp(prefix="bench_analyze_"))
    root.mkdir(parents=True, exist_ok=True)
    one = root / "daemon_14s.tlog"
    syn.write_daemon_tlog(one)
    hour = root / "daemon_1h.tlog"
    tile(one.read_bytes(), syn.T_END_S, hour)
    bench(hour, root / "out_daemon", "daemon-style 1 h")
    if DRONEKIT.is_file():
        dk = root / "dronekit_1h.tlog"
        data = DRONEKIT.read_bytes()
        tile(data[: len(data) - 19], 1377.1, dk)  # without its truncated last record
        bench(dk, root / "out_dronekit", "ArduCopter (dronekit) x3")
    print(f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")
    if args.keep is None:
        for p in sorted(root.rglob("*"), reverse=True):
            p.unlink() if p.is_file() else p.rmdir()
        root.rmdir()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
