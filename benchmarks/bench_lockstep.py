"""Lockstep loopback (`sim-bridge loopback --lockstep`): how fast, how repeatable, and
how it fares on a loaded machine. For each flavour it flies the loopback twice with
``--busy N`` busy-looping processes beside it, and prints the final error, the error at
20 s, the achieved simulated/wall ratio and whether the two metrics.json are identical.

    .venv/bin/python benchmarks/bench_lockstep.py [--busy 2] [--duration 30] [--out DIR]
    .venv/bin/python benchmarks/bench_lockstep.py --real-time [--busy 2] [--duration 60]

Requirement (issue 12), written before the measurement: both flavours converge below
0.06 m with two busy processes beside them, and two flights give identical metrics.json.
``--real-time`` (issue 11: "`sim-bridge loopback` on a machine loaded by two busy
processes ends below 0.06 m, both flavours"): one real-time flight per flavour (no
lockstep: the frames' latency and the ticks jitter with the load), final error against
the same 0.06 m.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import multiprocessing as mp
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sim_bridge.loopback import run_loopback  # noqa: E402

BOUND_M = 0.06


def _spin() -> None:  # a busy process: what a loaded board or CI runner has beside us
    while True:
        pass


@contextlib.contextmanager
def _busy(n: int) -> Iterator[None]:
    """``n`` busy-looping processes for the duration of the block."""
    hogs = [mp.Process(target=_spin, daemon=True) for _ in range(n)]
    for h in hogs:
        h.start()
    try:
        yield
    finally:
        for h in hogs:
            h.terminate()


def _real_time(out: Path, busy: int, duration_s: float) -> int:
    ok = True
    with _busy(busy):
        for ap_name in ("px4", "ardupilot"):
            d = out / f"{ap_name}_rt"
            t0 = time.monotonic()
            r = run_loopback(str(d), ap_name, speed=1.0, duration_s=duration_s,
                             progress=False)
            wall = time.monotonic() - t0
            good = r.converged and r.final_position_error_m < BOUND_M
            ok = ok and good
            print(f"{ap_name} real time: final {r.final_position_error_m:.4f} m, at 20 s "
                  f"{r.error_at_s.get('20', float('nan')):.4f} m, converged {r.converged}, "
                  f"{wall:.1f} s wall for {duration_s:g} s of servoing, {busy} busy "
                  f"processes beside; below {BOUND_M} m: {good}", flush=True)
    print(f"bench_lockstep --real-time: {'PASS' if ok else 'FAIL'} ({out})")
    return 0 if ok else 1


def _lockstep(out: Path, busy: int, duration_s: float) -> int:
    ok = True
    with _busy(busy):
        for ap_name in ("px4", "ardupilot"):
            rows = []
            for i in (1, 2):
                d = out / f"{ap_name}{i}"
                t0 = time.monotonic()
                r = run_loopback(str(d), ap_name, speed=0.0, duration_s=duration_s,
                                 progress=False, lockstep=True)
                wall = time.monotonic() - t0
                st = json.loads((d / "metrics.json").read_text())
                rows.append((r, wall, (d / "metrics.json").read_bytes()))
                print(f"{ap_name} run {i}: final {r.final_position_error_m:.4f} m, at 20 s "
                      f"{r.error_at_s.get('20', float('nan')):.4f} m, converged "
                      f"{st['converged']}, {wall:.1f} s wall for {duration_s:g} s of "
                      f"servoing, {busy} busy processes beside", flush=True)
            same = rows[0][2] == rows[1][2]
            good = all(r.final_position_error_m < BOUND_M and r.converged for r, _, _ in rows)
            ok = ok and same and good
            print(f"{ap_name}: metrics.json identical: {same}; below {BOUND_M} m: {good}")
    print(f"bench_lockstep: {'PASS' if ok else 'FAIL'} ({out})")
    return 0 if ok else 1


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--busy", type=int, default=2, help="busy-looping processes beside")
    ap.add_argument("--duration", type=float, default=30.0, help="servoing time [s]")
    ap.add_argument("--out", default=None)
    ap.add_argument("--real-time", action="store_true",
                    help="one real-time flight per flavour (issue 11), not lockstep")
    a = ap.parse_args()
    out = Path(a.out or tempfile.mkdtemp(prefix="bench_lockstep_"))
    fly = _real_time if a.real_time else _lockstep
    return fly(out, a.busy, a.duration)


if __name__ == "__main__":
    sys.exit(main())
