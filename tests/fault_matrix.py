"""The fault matrix: every row of :mod:`tests.fault_matrix_rows` flown in the loopback
(real ``sim-bridge serve`` + ``companion run --engage`` processes, MAVLink over UDP /
TCP, MJPEG camera), measured by the emulator's ground truth and the daemon's output and
tlog, and checked against the row's bounds (the requirement, written before the run).

``python -m tests.fault_matrix --out docs/fault_matrix.md --json docs/fault_matrix.json``
runs all rows one at a time (wrap it in ``flock /tmp/loopback.lock`` on a shared
machine), (re)writes the table and its "Known hazards" section
(:mod:`tests.fault_matrix_doc`) and the measured figures; ``--lockstep`` adds
``--lockstep`` to both command lines (every row but the real-time ones,
:attr:`Row.realtime`); ``--only TEXT`` runs the rows whose name contains TEXT.
``tests/test_fault_matrix.py`` runs the rows marked ``ci``. A row over one of its bounds
is a known hazard (exit 1), never re-bounded.
"""

from __future__ import annotations

import argparse
import csv
import math
import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sim_bridge.faults import FAULT_PARAMS, FaultEvent
from tests import fault_matrix_rows as rows_mod
from tests.daemon_harness import ROOT, XI_STAR, Flight, fly, tlog_messages
from tests.fault_matrix_rows import Row
from tests.restart_harness import RestartFlight, fly_with_restart
from tests.starve import Starver

SPEED = 1.0  # real-time rows
LOCKSTEP_SPEED = 4.0  # lockstep rows: the emulator's --speed cap
CI_LOCKSTEP = False  # tests/test_fault_matrix.py flies its rows in lockstep
MIN_REAL_TIME_FACTOR = 0.9  # a real-time row whose emulator ran slower is void (rerun)
SAFE_MODE = {"px4": "AUTO_LOITER", "ardupilot": "BRAKE"}  # the safe modes chosen (emulator names)
CONTROL_MODES = ("OFFBOARD", "GUIDED_NOGPS")
LAW_DEMANDS = ("rates", "attitude")  # the autopilot applies a companion setpoint
PASS, HAZARD, VOID = "pass", "hazard", "void"


@dataclass(frozen=True)
class Check:
    name: str
    ok: bool
    detail: str = ""
    value: float | None = None  # the measured figure (None: a yes/no check)
    bound: float | None = None
    void: bool = False  # failing it voids the flight (a measurement problem), no hazard


@dataclass(frozen=True)
class Result:
    row: Row
    checks: tuple[Check, ...]
    measured: str  # the measured outcome, one line
    wall_s: float
    out_dir: str
    lockstep: bool = False
    figures: dict[str, Any] = field(default_factory=dict)

    @property
    def status(self) -> str:
        if not self.checks or any(c.void and not c.ok for c in self.checks):
            return VOID
        return PASS if all(c.ok for c in self.checks) else HAZARD

    @property
    def passed(self) -> bool:
        return self.status == PASS

    def failures(self) -> str:
        return "; ".join(f"{c.name}: {c.detail}" for c in self.checks if not c.ok)

    def as_json(self) -> dict[str, Any]:
        return {"row": self.row.name, "flavour": self.row.flavour, "status": self.status,
                "lockstep": self.lockstep, "wall_s": round(self.wall_s, 1),
                "measured": self.measured, "figures": self.figures,
                "checks": [{"name": c.name, "ok": c.ok, "value": _round(c.value),
                            "bound": c.bound, "detail": c.detail} for c in self.checks]}


def _round(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), 4)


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


def _excursion(t: np.ndarray, p: np.ndarray, t0: float) -> float:
    p0 = np.array([np.interp(t0, t, p[:, i]) for i in range(3)])
    k = t >= t0
    return float(np.linalg.norm(p[k] - p0, axis=1).max()) if k.any() else math.nan


def _sink(t: np.ndarray, p: np.ndarray, t0: float, goal_height: bool) -> float:
    """Height lost after ``t0`` below the onset's height (``goal_height``: the goal's,
    for a fault acting before the approach); NED: z grows downwards."""
    z0 = float(XI_STAR[2]) if goal_height else float(np.interp(t0, t, p[:, 2]))
    k = t >= t0
    return max(0.0, float(p[k, 2].max()) - z0) if k.any() else math.nan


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
        return Check(name, True, value=value)
    ok = value is not None and math.isfinite(value) and value <= bound + 1e-9
    return Check(name, ok, f"{value if value is None else round(value, 3)}{unit} > "
                 f"{bound:g}{unit}" if not ok else "", value=value, bound=bound)


def _real_time(f: Flight, row: Row) -> list[Check]:
    """A real-time row's bounds assume the emulator kept real time (its achieved
    simulated / wall speed); slower, the flight is void (the whole machine was loaded)."""
    rtf = f.status.get("real_time_factor")
    ok = rtf is not None and rtf >= MIN_REAL_TIME_FACTOR
    return [Check(f"emulator real-time factor >= {MIN_REAL_TIME_FACTOR:g}", ok,
                  f"{rtf}", value=rtf, bound=None, void=True)]


# --------------------------------------------------------------------- evaluation
def evaluate_fly(row: Row, f: Flight) -> tuple[list[Check], str, dict[str, Any]]:
    ex = row.expect
    tr = transitions(f.stdout)
    t, pos = f.truth["t_s"], f.pos()
    ctl = np.array([m in CONTROL_MODES for m in f.modes])
    if not ctl.any():
        return [Check("servoed", False, "never in the control mode")], "never engaged", {}
    t_servo = float(t[ctl][0])
    rt = _real_time(f, row) if row.realtime else []
    fig: dict[str, Any] = {"t_servo_s": round(t_servo, 3),
                           "real_time_factor": f.status.get("real_time_factor")}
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
                  _le("error after onset", max_after, ex.excursion_m, " m"), *rt]
        trip = f"; {trips[0][2]} at t={trips[0][0]}: {trips[0][3]}" if trips else \
            "; no failsafe"
        after_txt = "" if ex.excursion_m is None else f", max {max_after:.3f} m after onset"
        text = (f"final {final:.3f} m, < 0.15 m after {settle:.1f} s of servo, path "
                f"{path_dev:.2f} m off the line{after_txt}{trip}")
        fig.update(final_err_m=_round(final), settle_s=_round(settle),
                   path_dev_m=_round(path_dev), max_err_after_onset_m=_round(max_after),
                   failsafe=[list(x) for x in trips])
        return checks, text + _rt_text(f, row), fig
    want = "FAILSAFE" if ex.kind == rows_mod.FAILSAFE else "PASSIVE"
    hit = next((x for x in tr if x[1] == "SERVO" and x[2] in ("FAILSAFE", "PASSIVE",
                                                              "DONE")), None)
    if hit is None or hit[2] != want:
        what = "none" if hit is None else f"{hit[2]} at t={hit[0]}: {hit[3]}"
        return [Check(want, False, what), *rt], f"no {want} ({what})", fig
    t_tr, reason = hit[0], hit[3]
    react = t_tr - row.onset_s
    sp = _setpoint_times(f.out / "companion.tlog")
    n_after = int((sp > t_tr + 1e-6).sum())
    held = _hold_mask(row, f.modes, _demands(f.out / "truth.csv"))
    t_hold = _held_from(t, held)
    t_ref_hold = t_tr if ex.react_s is None else row.onset_s
    hold_after = None if t_hold is None else max(0.0, t_hold - t_ref_hold)
    before = row.onset_s < t_servo  # the fault acts before the approach
    t_ref = t_tr if before else row.onset_s
    exc = _excursion(t, pos, t_ref)
    sink = _sink(t, pos, t_ref, goal_height=before)
    checks = [Check(want, True), Check("cause", ex.cause in reason, reason),
              Check("react", ex.react_s is None or -0.005 <= react <= ex.react_s + 1e-9,
                    f"{react:.3f} s not in [0, {ex.react_s}] s", value=react,
                    bound=ex.react_s),
              Check("no setpoint after", n_after == 0, f"{n_after} after t={t_tr}"),
              _le("held", hold_after, ex.hold_s, " s"),
              _le("excursion", exc, ex.excursion_m, " m"),
              _le("height lost", sink, ex.sink_m, " m"), *rt]
    ref = "failsafe" if ex.react_s is None else "onset"
    hold_txt = "not held at the end" if hold_after is None else \
        f"held {hold_after:.2f} s after the {ref}"
    text = (f"{want} {react:+.2f} s ({reason}); {n_after} setpoints after; {hold_txt} "
            f"(to t={t[-1]:.1f}); excursion {exc:.3f} m, height lost {sink:.3f} m")
    fig.update(transition_t_s=t_tr, react_s=_round(react), setpoints_after=n_after,
               hold_s=_round(hold_after), excursion_m=_round(exc), height_lost_m=_round(sink),
               reason=reason)
    return checks, text + _rt_text(f, row), fig


def _rt_text(f: Flight, row: Row) -> str:
    if not row.realtime:
        return ""
    st = f.status.get("starve", {})
    extra = "" if not st else (f"; daemon stopped {st['stalls']} times, {st['stopped_s']:.1f} "
                               f"s of {st['span_s']:.1f} s")
    return f"; emulator real-time factor {f.status.get('real_time_factor')}{extra}"


def evaluate_restart(row: Row, f: RestartFlight) -> tuple[list[Check], str, dict[str, Any]]:
    ex = row.expect
    sp1, sp2 = _setpoint_times(f.tlog1), _setpoint_times(f.tlog2)
    seg = f.segments[0]
    t, pos = seg.truth["t_s"], seg.pos()
    tr2 = transitions(f.stdout2)
    engaged2 = [x for x in tr2 if x[2] in ("PRESTREAM", "SERVO")]
    rtf = seg.status.get("real_time_factor")
    rt = [Check(f"emulator real-time factor >= {MIN_REAL_TIME_FACTOR:g}",
                rtf is not None and rtf >= MIN_REAL_TIME_FACTOR, f"{rtf}", value=rtf,
                void=True)]
    if ex.kind == rows_mod.DAEMON_RESTART:
        t_kill = float(sp1.max()) if sp1.size else math.nan
        held = _hold_mask(row, seg.modes, _demands(f.out / "truth1.csv"))
        t_hold = _held_from(t, held)
        hold_after = None if t_hold is None else max(0.0, t_hold - t_kill)
        exc = _excursion(t, pos, t_kill)
        sink = _sink(t, pos, t_kill, goal_height=False)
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
                  _le("excursion", exc, ex.excursion_m, " m"),
                  _le("height lost", sink, ex.sink_m, " m"), *rt]
        hold_txt = "not held at the end" if hold_after is None else \
            f"held {hold_after:.2f} s after the last logged setpoint"
        text = (f"killed at t~{t_kill:.2f} s; restarted: "
                f"{'passive (marker)' if passive else 'NOT passive'}, {sp2.size} setpoints,"
                f" {'engaged' if engaged2 else 'never engaged'}; {hold_txt} (to t="
                f"{t[-1]:.1f}); excursion {exc:.3f} m, height lost {sink:.3f} m; emulator "
                f"real-time factor {rtf}")
        fig = {"t_kill_s": _round(t_kill), "hold_s": _round(hold_after),
               "excursion_m": _round(exc), "height_lost_m": _round(sink),
               "setpoints_restarted": int(sp2.size), "real_time_factor": rtf}
        return checks, text, fig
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
                    f"{react:.3f} s", value=react, bound=ex.react_s),
              Check("no setpoint after", n_after == 0, f"{n_after}"),
              Check("rebooted autopilot: no setpoint accepted", acc2 == 0, f"{acc2}"),
              Check("rebooted autopilot never in the control mode", not ctl2,
                    "in " + ", ".join(sorted({m for m in seg2.modes if m in CONTROL_MODES}))
                    if seg2 is not None else ""), *rt]
    d1 = f"daemon exit {f.rc1}" + (", restarted by the supervisor with --engage: "
                                   + ("ENGAGED" if engaged2 else "stayed passive")
                                   if restarted else "")
    text = (f"{fs[2] if fs else 'no transition'} {react:+.2f} s after the stop "
            f"({fs[3] if fs else ''}); {n_after} setpoints after; {d1}; rebooted autopilot: "
            f"{acc2} setpoints accepted, {'in control mode' if ctl2 else 'never engaged'}; "
            f"emulator real-time factor {rtf}")
    fig = {"react_s": _round(react), "setpoints_after": n_after,
           "rebooted_setpoints_accepted": acc2, "real_time_factor": rtf}
    return checks, text, fig


# --------------------------------------------------------------------- running
def slug(row: Row) -> str:
    name = row.name.replace("+", "plus").replace("-", "minus")
    s = "".join(c if c.isalnum() else "_" for c in f"{name}_{row.flavour}".lower())
    return "_".join(x for x in s.split("_") if x)


def run_row(row: Row, work: Path, lockstep: bool = False) -> Result:
    """Fly one row (its output in ``work/<slug>``) at the product's daemon settings and
    check it; ``lockstep``: both processes with ``--lockstep`` unless the row is
    real-time."""
    tmp = work / slug(row)
    shutil.rmtree(tmp, ignore_errors=True)
    ls = lockstep and not row.realtime
    t0 = time.monotonic()
    fig: dict[str, Any] = {}
    try:
        if row.expect.kind in (rows_mod.DAEMON_RESTART, rows_mod.AUTOPILOT_RESTART):
            rf = fly_with_restart(tmp, row.flavour, "daemon" if row.expect.kind ==
                                  rows_mod.DAEMON_RESTART else "serve", row.t_event_s,
                                  speed=SPEED, servo_s=60.0, daemon_set=row.daemon_set,
                                  stale_set=False)
            checks, text, fig = evaluate_restart(row, rf)
        else:
            starver: list[Starver] = []

            def on_daemon(proc: subprocess.Popen[str]) -> Callable[[], None]:
                assert row.starve is not None
                starver.append(Starver(proc, row.starve))
                return starver[0].release

            flag = ("--lockstep",) if ls else ()
            f = fly(tmp, row.flavour, speed=LOCKSTEP_SPEED if ls else SPEED,
                    servo_s=row.servo_s, faults=[fault_mapping(e) for e in row.faults],
                    daemon_set=row.daemon_set, linger_s=row.linger_s,
                    daemon_timeout_s=row.servo_s + 60.0, stale_set=False, serve_args=flag,
                    daemon_args=flag, on_daemon=on_daemon if row.starve else None)
            if starver:
                f.status["starve"] = starver[0].figures()
            checks, text, fig = evaluate_fly(row, f)
            if starver:
                fig["starve"] = starver[0].figures()
    except Exception as exc:  # a broken flight is a void row, the matrix goes on
        checks, text = [Check("flight", False, f"{type(exc).__name__}: {exc}", void=True)], \
            "error"
    return Result(row, tuple(checks), text, time.monotonic() - t0, str(tmp), ls, fig)


def main(argv: list[str] | None = None) -> int:
    from tests.fault_matrix_doc import write_outputs

    ap = argparse.ArgumentParser(prog="python -m tests.fault_matrix", description=__doc__)
    ap.add_argument("--out", default=str(ROOT / "docs" / "fault_matrix.md"))
    ap.add_argument("--json", default=None, help="the measured figures (JSON)")
    ap.add_argument("--work", default=str(ROOT / "out" / "fault_matrix"),
                    help="flight outputs (one directory per row)")
    ap.add_argument("--lockstep", action="store_true",
                    help="fly every row but the real-time ones in lockstep")
    ap.add_argument("--only", action="append", default=[], help="rows whose name contains")
    a = ap.parse_args(argv)
    rows = [r for r in rows_mod.ROWS if not a.only or any(s in r.name for s in a.only)]
    work = Path(a.work).resolve()
    work.mkdir(parents=True, exist_ok=True)
    results: list[Result] = []
    t0 = time.monotonic()
    for i, row in enumerate(rows, 1):
        print(f"[{i}/{len(rows)}] {row.name} ({row.flavour}) ...", file=sys.stderr, flush=True)
        r = run_row(row, work, a.lockstep)
        results.append(r)
        print(f"[{i}/{len(rows)}] {r.status.upper()} {r.wall_s:.0f} s: {r.measured}"
              + ("" if r.passed else f" -- {r.failures()}"), file=sys.stderr, flush=True)
    total = time.monotonic() - t0
    cmd = "python -m tests.fault_matrix" + (" --lockstep" if a.lockstep else "") + \
        " --out docs/fault_matrix.md --json docs/fault_matrix.json"
    write_outputs(results, total, cmd, Path(a.out), None if a.json is None else Path(a.json))
    n = {k: sum(r.status == k for r in results) for k in (PASS, HAZARD, VOID)}
    print(f"fault matrix: {n[PASS]} pass, {n[HAZARD]} known hazards, {n[VOID]} void of "
          f"{len(results)} in {total:.0f} s; wrote {a.out}", file=sys.stderr)
    return 0 if n[PASS] == len(results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
