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
import json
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
from tests.daemon_harness import ROOT, XI_STAR, Flight, fly
from tests.fault_matrix_measure import (
    CONTROL_MODES,
    MIN_REAL_TIME_FACTOR,
    Check,
    _demands,
    _excursion,
    _held_from,
    _hold_mask,
    _le,
    _round,
    _setpoint_times,
    _sink,
    evaluate_restart,
    transitions,
)
from tests.fault_matrix_rows import Row
from tests.restart_harness import fly_with_restart
from tests.starve import Starver

SPEED = 1.0  # real-time rows
PASS, HAZARD, VOID = "pass", "hazard", "void"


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
                "out_dir": self.out_dir,
                "checks": [{"name": c.name, "ok": c.ok, "value": _round(c.value),
                            "bound": c.bound, "detail": c.detail, "void": c.void}
                           for c in self.checks]}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Result:
        """A row's result as :meth:`as_json` wrote it (``--update``: kept, not flown)."""
        row = next(r for r in rows_mod.ROWS if (r.name, r.flavour) == (d["row"],
                                                                         d["flavour"]))
        checks = tuple(Check(c["name"], c["ok"], c["detail"], c["value"], c["bound"],
                             c.get("void", False)) for c in d["checks"])
        return cls(row, checks, d["measured"], d["wall_s"], d.get("out_dir", ""),
                   d["lockstep"], d["figures"])


def fault_mapping(e: FaultEvent) -> dict[str, Any]:
    """A :class:`FaultEvent` as the emulator's YAML ``faults:`` entry."""
    d: dict[str, Any] = {"kind": e.kind, "start_s": e.start_s}
    if math.isfinite(e.end_s):
        d["end_s"] = e.end_s
    for k in FAULT_PARAMS[e.kind]:
        v = getattr(e, k)
        d[k] = list(v) if isinstance(v, tuple) else v
    return d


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
        before = row.onset_s < t_servo  # the fault acts before the approach
        sink = _sink(t, pos, t_servo if before else row.onset_s, goal_height=before)
        checks = [Check("exit 0", f.rc == 0, f"rc {f.rc}"),
                  Check("no failsafe", not trips, "; ".join(f"t={x[0]} {x[2]}: {x[3]}"
                                                           for x in trips)),
                  _le("final error", final, ex.final_err_m, " m"),
                  _le("settle", settle, ex.settle_s, " s"),
                  _le("path off the line", path_dev, ex.path_dev_m, " m"),
                  _le("error after onset", max_after, ex.excursion_m, " m"),
                  _le("height lost", sink, ex.sink_m, " m"), *rt]
        trip = f"; {trips[0][2]} at t={trips[0][0]}: {trips[0][3]}" if trips else \
            "; no failsafe"
        after_txt = "" if ex.excursion_m is None else f", max {max_after:.3f} m after onset"
        after_txt += "" if ex.sink_m is None else f", height lost {sink:.3f} m"
        text = (f"final {final:.3f} m, < 0.15 m after {settle:.1f} s of servo, path "
                f"{path_dev:.2f} m off the line{after_txt}{trip}")
        fig.update(final_err_m=_round(final), settle_s=_round(settle),
                   path_dev_m=_round(path_dev), max_err_after_onset_m=_round(max_after),
                   height_lost_m=_round(sink),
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


# --------------------------------------------------------------------- running
def slug(row: Row) -> str:
    name = row.name.replace("+", "plus").replace("-", "minus")
    s = "".join(c if c.isalnum() else "_" for c in f"{name}_{row.flavour}".lower())
    return "_".join(x for x in s.split("_") if x)


def lockstep_available() -> bool:
    """``sim-bridge serve --lockstep`` is there (tests/test_fault_matrix.py flies its
    rows in lockstep when it is)."""
    import importlib.util

    return importlib.util.find_spec("sim_bridge.serve_lockstep") is not None


CI_LOCKSTEP = lockstep_available()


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

            f = fly(tmp, row.flavour, speed=None if ls else SPEED, servo_s=row.servo_s,
                    faults=[fault_mapping(e) for e in row.faults], daemon_set=row.daemon_set,
                    linger_s=row.linger_s, daemon_timeout_s=row.servo_s + 60.0,
                    lockstep=ls, stale_set=False,
                    on_daemon=on_daemon if row.starve else None)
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
    ap.add_argument("--update", action="store_true", help="with --only and --json: fly "
                    "only those rows, keep the others' results from the JSON")
    a = ap.parse_args(argv)
    rows = [r for r in rows_mod.ROWS if not a.only or any(s in r.name for s in a.only)]
    kept: dict[tuple[str, str], Result] = {}
    if a.update and a.json and Path(a.json).exists():
        old = json.loads(Path(a.json).read_text())
        kept = {(d["row"], d["flavour"]): Result.from_json(d) for d in old["rows"]}
    work = Path(a.work).resolve()
    work.mkdir(parents=True, exist_ok=True)
    results: list[Result] = []
    t0 = time.monotonic()
    for i, row in enumerate(rows, 1):
        print(f"[{i}/{len(rows)}] {row.name} ({row.flavour}) ...", file=sys.stderr, flush=True)
        r = run_row(row, work, a.lockstep)
        if r.status == VOID:  # a measurement problem (load, a broken flight): once more
            print(f"[{i}/{len(rows)}] VOID ({r.failures()}): flying it again",
                  file=sys.stderr, flush=True)
            r = run_row(row, work, a.lockstep)
            r.figures["rerun_after_void"] = True
        results.append(r)
        print(f"[{i}/{len(rows)}] {r.status.upper()} {r.wall_s:.0f} s: {r.measured}"
              + ("" if r.passed else f" -- {r.failures()}"), file=sys.stderr, flush=True)
    total = time.monotonic() - t0
    if kept:
        flown = {(r.row.name, r.row.flavour): r for r in results}
        results = [flown.get((r.name, r.flavour)) or kept[(r.name, r.flavour)]
                   for r in rows_mod.ROWS if (r.name, r.flavour) in flown or
                   (r.name, r.flavour) in kept]
        total += float(old["total_s"])
    cmd = "python -m tests.fault_matrix" + (" --lockstep" if a.lockstep else "") + \
        " --out docs/fault_matrix.md --json docs/fault_matrix.json"
    write_outputs(results, total, cmd, Path(a.out), None if a.json is None else Path(a.json))
    n = {k: sum(r.status == k for r in results) for k in (PASS, HAZARD, VOID)}
    print(f"fault matrix: {n[PASS]} pass, {n[HAZARD]} known hazards, {n[VOID]} void of "
          f"{len(results)} in {total:.0f} s; wrote {a.out}", file=sys.stderr)
    return 0 if n[PASS] == len(results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
