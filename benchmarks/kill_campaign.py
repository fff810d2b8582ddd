"""The data-safety campaign (docs/reliability.md, "Data safety"): SIGKILL `companion run`
at random moments of loopback flights, and fly with the tlog's disk failing.

    flock /tmp/loopback.lock .venv/bin/python -m benchmarks.kill_campaign --kills 25

- ``--kills N`` daemon runs against `sim-bridge serve` (PX4, real time), ``--per-session``
  of them per emulator process, each in its own directory (its own session marker),
  SIGKILLed 0.5-11 s after its link came up (pre-engage phases or servoing). Each tlog
  must parse with companion.logs.reader.read_tlog and pymavlink (at most one truncated
  final record, no CRC error, no garbage) and end at most 100 ms before the kill (wall
  clock against the records' UNIX-µs stamps). After the first kill while servoing in a
  session, a restart with --engage in its directory must come up passive.
- Disks (skipped with ``--no-disk``; the kinds need root or user namespaces, ext4 needs
  loop devices): ENOSPC (``/dev/full``) and EROFS (read-only tmpfs) from the start, a
  tmpfs filling up mid-flight (and given back), an ext4 turning read-only mid-flight.
  Each must warn (stdout and STATUSTEXT) and keep the setpoints at rate; mid-flight the
  flight must converge.

Prints one line per run and the figures; writes ``--out``/results.json. Exit code 1 if a
check failed.
"""

from __future__ import annotations

import argparse
import json
import random
import statistics
import sys
import tempfile
from dataclasses import asdict
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.data_safety_disk import (  # noqa: E402
    DiskResult,
    disk_at_start,
    disk_midflight,
    loop_available,
    mounts_available,
)
from tests.data_safety_harness import (  # noqa: E402
    LOSS_BUDGET_MS,
    KillResult,
    emulator,
    kill_run,
    restart_is_passive,
)


def kills(tmp: Path, n: int, per_session: int, seed: int) -> tuple[list[KillResult],
                                                                  list[bool]]:
    rng = random.Random(seed)
    results: list[KillResult] = []
    passive: list[bool] = []
    run = 0
    while run < n:
        with emulator(tmp / f"session{run // per_session:02d}") as s:
            checked = False
            for _ in range(min(per_session, n - run)):
                r = kill_run(s, run, rng, (0.5, 11.0))
                results.append(r)
                print(f"kill {run:2d}: {r.phase:<11} after {r.delay_s:5.2f} s: loss "
                      f"{r.loss_ms:6.1f} ms, {r.check['n_records']} records, truncated "
                      f"{r.check['n_truncated']}, crc errors {r.check['n_crc_errors']}, "
                      f"pymavlink {r.check['n_pymavlink']}: {'ok' if r.ok else 'FAIL'}",
                      flush=True)
                run += 1
                if r.phase == "SERVO" and not checked:
                    ok, _ = restart_is_passive(s, s.tmp / f"kill{r.run:02d}")
                    passive.append(ok)
                    checked = True
                    print(f"restart after kill {r.run} with --engage: "
                          f"{'passive, no setpoint' if ok else 'FAIL'}", flush=True)
    return results, passive


def disk_ok(r: DiskResult, midflight: bool) -> bool:
    ok = r.rc == 0 and bool(r.warnings) and bool(r.statustexts) and r.rate_ok(under_load=False)
    if midflight:
        ok = ok and r.err_end_m is not None and r.err_end_m < 0.15
    return ok


def disks(tmp: Path) -> dict[str, Any]:
    out: dict[str, Any] = {}
    if not mounts_available():
        print("disks: no private mount namespace; only /dev/full")
    with emulator(tmp / "disk_start") as s:
        for kind in ("dev_full", "tmpfs_ro") if mounts_available() else ("dev_full",):
            r = disk_at_start(s, kind)
            out[f"{kind} at start"] = {**r.summary(), "ok": disk_ok(r, False)}
    kinds = (["tmpfs"] if mounts_available() else []) + (["ext4"] if loop_available() else [])
    for kind in kinds:
        r = disk_midflight(tmp / f"disk_{kind}", kind, servo_s=20.0)
        out[f"{kind} mid-flight"] = {**r.summary(), "ok": disk_ok(r, True)}
    for name, d in out.items():
        print(f"disk {name}: {'ok' if d['ok'] else 'FAIL'}: setpoints {d['sp_rate_hz']:.1f} "
              f"Hz, longest gap {1e3 * d['sp_max_gap_s']:.0f} ms, end error "
              f"{d['err_end_m']}, first warning: {(d['warnings'] or ['NONE'])[0]}",
              flush=True)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--kills", type=int, default=25)
    ap.add_argument("--per-session", type=int, default=9)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--no-disk", action="store_true")
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "kill_campaign")
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix="kill_campaign_"))
    res, passive = kills(tmp, a.kills, a.per_session, a.seed)
    loss = [r.loss_ms for r in res if r.loss_ms is not None]
    figures = {
        "kills": len(res), "all_parsed": all(r.parsed for r in res),
        "loss_ms_max": max(loss), "loss_ms_median": statistics.median(loss),
        "loss_ms_min": min(loss), "budget_ms": LOSS_BUDGET_MS,
        "phases": {p: sum(r.phase == p for r in res) for p in sorted({r.phase for r in res})},
        "truncated_final_records": sum(r.check["n_truncated"] for r in res),
        "restarts_passive": passive,
    }
    print(json.dumps(figures))
    out: dict[str, Any] = {"figures": figures, "kills": [asdict(r) for r in res]}
    if not a.no_disk:
        out["disks"] = disks(tmp)
    (a.out / "results.json").write_text(json.dumps(out, indent=1))
    ok = all(r.ok for r in res) and all(passive) and bool(passive) and \
        all(d["ok"] for d in out.get("disks", {}).values())
    print(f"campaign {'passed' if ok else 'FAILED'}; results in {a.out / 'results.json'}; "
          f"runs in {tmp}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
