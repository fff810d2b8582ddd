"""The fault matrix's measurements (:mod:`tests.fault_matrix`): a check against a bound,
the daemon's transitions, the hold, the excursion and the height lost from the ground
truth, and the evaluation of the restart rows."""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tests import fault_matrix_rows as rows_mod
from tests.daemon_harness import XI_STAR, tlog_messages
from tests.fault_matrix_rows import Row
from tests.restart_harness import RestartFlight

MIN_REAL_TIME_FACTOR = 0.9  # a real-time row whose emulator ran slower is void (rerun)
SAFE_MODE = {"px4": "AUTO_LOITER", "ardupilot": "BRAKE"}  # the safe modes chosen (emulator names)
CONTROL_MODES = ("OFFBOARD", "GUIDED_NOGPS")
LAW_DEMANDS = ("rates", "attitude")  # the autopilot applies a companion setpoint


@dataclass(frozen=True)
class Check:
    name: str
    ok: bool
    detail: str = ""
    value: float | None = None  # the measured figure (None: a yes/no check)
    bound: float | None = None
    void: bool = False  # failing it voids the flight (a measurement problem), no hazard


def _round(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), 4)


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
