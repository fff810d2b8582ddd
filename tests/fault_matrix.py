"""The fault matrix: every row of :mod:`tests.fault_matrix_rows` flown in the loopback
(real ``sim-bridge serve`` + ``companion run --engage`` processes, MAVLink over UDP /
TCP, MJPEG camera, real time), measured by the emulator's ground truth and the daemon's
output and tlog, and checked against the row's expected outcome.

``python -m tests.fault_matrix --out docs/fault_matrix.md`` runs all rows (one at a
time: wrap it in ``flock /tmp/loopback.lock`` on a shared machine) and (re)writes the
table; ``--only TEXT`` runs the rows whose name contains TEXT (the table then holds only
those). ``tests/test_fault_matrix.py`` runs the rows marked ``ci``.
"""

from __future__ import annotations

import argparse
import csv
import math
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sim_bridge.faults import FAULT_PARAMS, FaultEvent
from tests import fault_matrix_rows as rows_mod
from tests.daemon_harness import ROOT, XI_STAR, Flight, fly, tlog_messages
from tests.fault_matrix_rows import Row
from tests.restart_harness import RestartFlight, fly_with_restart

SPEED = 1.0
SAFE_MODE = {"px4": "AUTO_LOITER", "ardupilot": "BRAKE"}  # the safe modes chosen (emulator names)
CONTROL_MODES = ("OFFBOARD", "GUIDED_NOGPS")
LAW_DEMANDS = ("rates", "attitude")  # the autopilot applies a companion setpoint


@dataclass(frozen=True)
class Check:
    name: str
    ok: bool
    detail: str = ""


@dataclass(frozen=True)
class Result:
    row: Row
    checks: tuple[Check, ...]
    measured: str  # the measured outcome, one line
    wall_s: float
    out_dir: str

    @property
    def passed(self) -> bool:
        return bool(self.checks) and all(c.ok for c in self.checks)

    def failures(self) -> str:
        return "; ".join(f"{c.name}: {c.detail}" for c in self.checks if not c.ok)


def fault_mapping(e: FaultEvent) -> dict[str, Any]:
    """A :class:`FaultEvent` as the emulator's YAML ``faults:`` entry."""
    d: dict[str, Any] = {"kind": e.kind, "start_s": e.start_s}
    if math.isfinite(e.end_s):
        d["end_s"] = e.end_s
    for k in FAULT_PARAMS[e.kind]:
        v = getattr(e, k)
        d[k] = list(v) if isinstance(v, tuple) else v
    return d


def transitions(stdout: str) -> list[tuple[float, str, str, str]]:
    """(t_s, src, dst, reason) of the daemon's state-machine lines."""
    out = []
    for line in stdout.splitlines():
        if not line.startswith("companion: t=") or " -> " not in line:
            continue
        head, _, reason = line[len("companion: "):].partition(": ")
        f = head.split()
        if len(f) == 4 and f[2] == "->":
            out.append((float(f[0][2:]), f[1], f[3], reason))
    return out


def _demands(path: Path) -> list[str]:
    with open(path, encoding="utf-8") as fh:
        return [r["demand"] for r in csv.DictReader(fh)]


def _setpoint_times(tlog: Path) -> np.ndarray:
    if not tlog.exists():
        return np.zeros(0)
    sp = tlog_messages(tlog, {"SET_ATTITUDE_TARGET"})
    return np.array([m.time_boot_ms * 1e-3 for m in sp])


def _held_from(t: np.ndarray, held: np.ndarray) -> float | None:
    """The time from which ``held`` is true to the end (None: not held at the end)."""
    if held.size == 0 or not held[-1]:
        return None
    bad = np.flatnonzero(~held)
    return float(t[0] if bad.size == 0 else t[min(bad[-1] + 1, t.size - 1)])


def _excursion(t: np.ndarray, p: np.ndarray, t0: float, window_s: float | None = None
               ) -> float:
    p0 = np.array([np.interp(t0, t, p[:, i]) for i in range(3)])
    k = (t >= t0) & (t <= t0 + (math.inf if window_s is None else window_s))
    return float(np.linalg.norm(p[k] - p0, axis=1).max()) if k.any() else math.nan


def _hold_mask(row: Row, modes: list[str], demands: list[str]) -> np.ndarray:
    kind = row.expect.hold
    if kind == "safe":
        return np.array([m == SAFE_MODE[row.flavour] for m in modes])
    if kind == "pilot":
        mode = next(e.mode for e in row.faults if e.kind == "pilot_mode")
        return np.array([m == mode for m in modes])
    return np.array([d not in LAW_DEMANDS for d in demands])


def _le(name: str, value: float | None, bound: float | None, unit: str = "") -> Check:
    if bound is None:
        return Check(name, True)
    ok = value is not None and math.isfinite(value) and value <= bound
    return Check(name, ok, f"{value if value is None else round(value, 3)}{unit} > "
                 f"{bound:g}{unit}" if not ok else "")


# --------------------------------------------------------------------- evaluation
def evaluate_fly(row: Row, f: Flight) -> tuple[list[Check], str]:
    ex = row.expect
    tr = transitions(f.stdout)
    t, pos = f.truth["t_s"], f.pos()
    ctl = np.array([m in CONTROL_MODES for m in f.modes])
    if not ctl.any():
        return [Check("servoed", False, "never in the control mode")], "never engaged"
    t_servo = float(t[ctl][0])
    if ex.kind == rows_mod.CONVERGE:
        e = f.err_m()
        t_end = float(t[ctl][-1])
        final = float(e[ctl & (t >= t_end - 2.0)].max())
        inside = ctl & (e < 0.15)
        settle = float(t[inside][0]) - t_servo if inside.any() else math.inf
        after = ctl & (t >= row.onset_s)
        max_after = float(e[after].max()) if after.any() else math.nan
        p0 = pos[ctl][0]
        u = (XI_STAR - p0) / np.linalg.norm(XI_STAR - p0)
        q = pos[ctl] - p0
        path_dev = float(np.linalg.norm(q - np.outer(q @ u, u), axis=1).max())
        trips = [x for x in tr if x[2] in ("FAILSAFE", "PASSIVE")]
        checks = [Check("exit 0", f.rc == 0, f"rc {f.rc}"),
                  Check("no failsafe", not trips, "; ".join(f"t={x[0]} {x[2]}: {x[3]}"
                                                           for x in trips)),
                  _le("final error", final, ex.final_err_m, " m"),
                  _le("settle", settle, ex.settle_s, " s"),
                  _le("path off the line", path_dev, ex.path_dev_m, " m"),
                  _le("error after onset", max_after, ex.excursion_m, " m")]
        trip = f"; {trips[0][2]} at t={trips[0][0]}: {trips[0][3]}" if trips else \
            "; no failsafe"
        after_txt = "" if ex.excursion_m is None else f", max {max_after:.3f} m after onset"
        text = (f"final {final:.3f} m, < 0.15 m after {settle:.1f} s of servo, path "
                f"{path_dev:.2f} m off the line{after_txt}{trip}")
        return checks, text
    want = "FAILSAFE" if ex.kind == rows_mod.FAILSAFE else "PASSIVE"
    hit = next((x for x in tr if x[1] == "SERVO" and x[2] in ("FAILSAFE", "PASSIVE",
                                                              "DONE")), None)
    if hit is None or hit[2] != want:
        what = "none" if hit is None else f"{hit[2]} at t={hit[0]}: {hit[3]}"
        return [Check(want, False, what)], f"no {want} ({what})"
    t_tr, reason = hit[0], hit[3]
    react = t_tr - row.onset_s
    sp = _setpoint_times(f.out / "companion.tlog")
    n_after = int((sp > t_tr + 1e-6).sum())
    held = _hold_mask(row, f.modes, _demands(f.out / "truth.csv"))
    t_hold = _held_from(t, held)
    hold_after = None if t_hold is None else t_hold - t_tr
    exc = _excursion(t, pos, row.onset_s)
    checks = [Check(want, True), Check("cause", ex.cause in reason, reason),
              Check("react", -0.005 <= react <= (ex.react_s or 0.0) + 1e-9,
                    f"{react:.3f} s not in [0, {ex.react_s}] s"),
              Check("no setpoint after", n_after == 0, f"{n_after} after t={t_tr}"),
              _le("held", hold_after, ex.hold_s, " s"),
              _le("excursion", exc, ex.excursion_m, " m")]
    hold_txt = "not held at the end" if hold_after is None else f"held {hold_after:+.2f} s"
    text = (f"{want} {react:+.2f} s ({reason}); {n_after} setpoints after; {hold_txt} "
            f"(to t={t[-1]:.1f}); excursion {exc:.3f} m")
    return checks, text


def evaluate_restart(row: Row, f: RestartFlight) -> tuple[list[Check], str]:
    ex = row.expect
    sp1, sp2 = _setpoint_times(f.tlog1), _setpoint_times(f.tlog2)
    seg = f.segments[0]
    t, pos = seg.truth["t_s"], seg.pos()
    tr2 = transitions(f.stdout2)
    engaged2 = [x for x in tr2 if x[2] in ("PRESTREAM", "SERVO")]
    if ex.kind == rows_mod.DAEMON_RESTART:
        t_kill = float(sp1.max()) if sp1.size else math.nan
        held = _hold_mask(row, seg.modes, _demands(f.out / "truth1.csv"))
        t_hold = _held_from(t, held)
        hold_after = None if t_hold is None else t_hold - t_kill
        exc = _excursion(t, pos, t_kill, ex.excursion_window_s)
        drift = _excursion(t, pos, t_kill)
        passive = "coming up passive" in f.stdout2
        # in the safe mode the restarted daemon measures the hover and gets READY: only the
        # marker keeps it from engaging; left in the control mode it hands the orphan to
        # the safe mode and may still wait for a precondition (WAIT_TARGET) meanwhile
        want = ("READY",) if ex.hold == "safe" else ("READY", "WAIT_TARGET")
        checks = [Check("killed while servoing", f.t_servo_s is not None and sp1.size > 0),
                  Check("restarted daemon warns, passive", passive, f.stdout2[-400:]),
                  Check(f"restarted daemon {' or '.join(want)}",
                        any(x[2] in want for x in tr2), f"never {want}: the check is void"),
                  Check("restarted daemon never engages", not engaged2, str(engaged2)),
                  Check("no setpoint from the restarted daemon", sp2.size == 0,
                        f"{sp2.size} sent"),
                  _le("held", hold_after, ex.hold_s, " s"),
                  _le("excursion", exc, ex.excursion_m, " m")]
        hold_txt = "not held at the end" if hold_after is None else \
            f"held {hold_after:+.2f} s after the last logged setpoint"
        text = (f"killed at t~{t_kill:.2f} s; restarted: "
                f"{'passive (marker)' if passive else 'NOT passive'}, {sp2.size} setpoints,"
                f" {'engaged' if engaged2 else 'never engaged'}; {hold_txt}; excursion "
                f"{exc:.3f} m" + ("" if ex.excursion_window_s is None else
                                  f" in {ex.excursion_window_s:g} s, {drift:.2f} m by "
                                  f"t={t[-1]:.1f}"))
        return checks, text
    t_stop = float(t[-1])
    tr1 = transitions(f.stdout1)
    fs = next((x for x in tr1 if x[1] == "SERVO"), None)
    react = math.nan if fs is None else fs[0] - t_stop
    n_after = 0 if fs is None else int((sp1 > fs[0] + 1e-6).sum())
    seg2 = f.segments[1] if len(f.segments) > 1 else None
    acc2 = None if seg2 is None else seg2.status.get("counters", {}).get("setpoints_accepted")
    ctl2 = seg2 is not None and any(m in CONTROL_MODES for m in seg2.modes)
    restarted = bool(f.stdout2)
    checks = [Check("FAILSAFE", fs is not None and fs[2] == "FAILSAFE", str(fs)),
              Check("react", fs is not None and -0.005 <= react <= (ex.react_s or 0) + 1e-9,
                    f"{react:.3f} s"),
              Check("no setpoint after", n_after == 0, f"{n_after}"),
              Check("rebooted autopilot: no setpoint accepted", acc2 == 0, f"{acc2}"),
              Check("rebooted autopilot never in the control mode", not ctl2,
                    "in " + ", ".join(sorted({m for m in seg2.modes if m in CONTROL_MODES}))
                    if seg2 is not None else ""),
              Check("no setpoint to the rebooted autopilot", sp2.size == 0,
                    f"{sp2.size} from the restarted daemon")]
    d1 = f"daemon exit {f.rc1}" + (", restarted by the supervisor with --engage: "
                                   + ("ENGAGED" if engaged2 else "stayed passive")
                                   if restarted else "")
    text = (f"{fs[2] if fs else 'no transition'} {react:+.2f} s after the stop "
            f"({fs[3] if fs else ''}); {n_after} setpoints after; {d1}; rebooted autopilot: "
            f"{acc2} setpoints accepted, {'in control mode' if ctl2 else 'never engaged'}")
    return checks, text


# --------------------------------------------------------------------- running
def slug(row: Row) -> str:
    name = row.name.replace("+", "plus").replace("-", "minus")
    s = "".join(c if c.isalnum() else "_" for c in f"{name}_{row.flavour}".lower())
    return "_".join(x for x in s.split("_") if x)


def run_row(row: Row, work: Path) -> Result:
    """Fly one row (its output in ``work/<slug>``) and check it."""
    tmp = work / slug(row)
    shutil.rmtree(tmp, ignore_errors=True)
    t0 = time.monotonic()
    try:
        if row.expect.kind in (rows_mod.DAEMON_RESTART, rows_mod.AUTOPILOT_RESTART):
            rf = fly_with_restart(tmp, row.flavour, "daemon" if row.expect.kind ==
                                  rows_mod.DAEMON_RESTART else "serve", row.t_event_s, speed=SPEED,
                                  servo_s=60.0, daemon_set=row.daemon_set)
            checks, text = evaluate_restart(row, rf)
        else:
            f = fly(tmp, row.flavour, speed=SPEED, servo_s=row.servo_s,
                    faults=[fault_mapping(e) for e in row.faults], daemon_set=row.daemon_set,
                    linger_s=row.linger_s, daemon_timeout_s=row.servo_s + 60.0)
            checks, text = evaluate_fly(row, f)
    except Exception as exc:  # a broken flight is a failed row, the matrix goes on
        checks, text = [Check("flight", False, f"{type(exc).__name__}: {exc}")], "error"
    return Result(row, tuple(checks), text, time.monotonic() - t0, str(tmp))


def table(results: list[Result], total_s: float, command: str) -> str:
    n_pass = sum(r.passed for r in results)
    lines = [
        "# Fault matrix", "",
        "Generated by `" + command + "` (do not edit by hand). Every row is one loopback",
        "flight: real `sim-bridge serve` and `companion run --engage` processes, MAVLink",
        "over UDP (PX4) / TCP (ArduPilot), MJPEG camera, real time, the built-in scenario",
        "(start 2.7 m from the desired pose). Rows and bounds: `tests/fault_matrix_rows.py`;",
        "measurement: `tests/fault_matrix.py`; CI subset: `tests/test_fault_matrix.py`.", "",
        "Settings: the product's daemon config (`configs/daemon/emulator_*.yaml`) with",
        "`link.attitude_stale_s = 0.8` (the loopback harness's STALE_SET for the loaded",
        "test machine; product default 0.2 s); `link.heartbeat_timeout_s` 3 s,",
        "`link.attitude_rate_min_ratio` 0.8 (of 100 Hz, over the last 1 s),",
        "`daemon.machine.target_lost_max_s` 0.5 s; PX4 `COM_OF_LOSS_T` 1 s, ArduPilot",
        "`GUID_TIMEOUT` 3 s. Times are the autopilot's clock; onsets: t = 8 s (persistent",
        "faults, during the approach; servo starts at ~5.2 s), 14 s (failsafe rows,",
        "mid-approach), 26 s (transients after convergence). Errors are |xi - xi*| by the",
        "emulator's ground truth; the excursion is the distance from the position at the",
        "onset; \"held\" is when the vehicle is in the safe mode (or the pilot's mode, or",
        "no longer applying a companion setpoint) for good, relative to the transition.", "",
        f"**{n_pass} / {len(results)} rows pass**; total run time {total_s / 60:.1f} min.", "",
        "| # | row | autopilot | fault | expected | measured | result |",
        "|---|---|---|---|---|---|---|",
    ]
    for i, r in enumerate(results, 1):
        res = "PASS" if r.passed else "**FAIL**: " + r.failures().replace("|", "/")
        exp = r.row.expect.text() + (f" ({r.row.note})" if r.row.note else "")
        lines.append(f"| {i} | {r.row.name} | {r.row.flavour} | {r.row.fault_text()} | {exp} "
                     f"| {r.measured.replace('|', '/')} | {res} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.fault_matrix", description=__doc__)
    ap.add_argument("--out", default=str(ROOT / "docs" / "fault_matrix.md"))
    ap.add_argument("--work", default=str(ROOT / "out" / "fault_matrix"),
                    help="flight outputs (one directory per row)")
    ap.add_argument("--only", action="append", default=[], help="rows whose name contains")
    a = ap.parse_args(argv)
    rows = [r for r in rows_mod.ROWS if not a.only or any(s in r.name for s in a.only)]
    work = Path(a.work).resolve()
    work.mkdir(parents=True, exist_ok=True)
    results: list[Result] = []
    t0 = time.monotonic()
    for i, row in enumerate(rows, 1):
        print(f"[{i}/{len(rows)}] {row.name} ({row.flavour}) ...", file=sys.stderr, flush=True)
        r = run_row(row, work)
        results.append(r)
        print(f"[{i}/{len(rows)}] {'PASS' if r.passed else 'FAIL'} {r.wall_s:.0f} s: "
              f"{r.measured}" + ("" if r.passed else f" -- {r.failures()}"), file=sys.stderr,
              flush=True)
    total = time.monotonic() - t0
    cmd = "python -m tests.fault_matrix --out docs/fault_matrix.md"
    Path(a.out).write_text(table(results, total, cmd))
    print(f"fault matrix: {sum(r.passed for r in results)}/{len(results)} pass in "
          f"{total:.0f} s; wrote {a.out}", file=sys.stderr)
    return 0 if all(r.passed for r in results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
