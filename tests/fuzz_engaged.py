"""Engaged fuzz target: the daemon SERVOING (phase SERVO, law running) receives fuzzed
ATTITUDE (angles, times), gyro (ATTITUDE's rates) and camera frames.

A real ``sim-bridge serve`` (PX4 flavour) and a real ``companion run --engage`` (the
product's defaults, ``attitude_stale_s`` 0.2 s) talk through the proxies of
:mod:`tests.fuzz_live`; the vehicle starts 0.12 m from xi* so that the daemon holds
the pose when the bursts come. Bursts are scheduled in autopilot time once the daemon has
printed ``-> SERVO``. The checks, all with numbers:

- ``alive``: the daemon process is running at the end of each burst; ``exit``: it exits
  0 on SIGTERM at the end, with no traceback.
- ``setpoint``: every SET_ATTITUDE_TARGET it sends is finite, roll/pitch rate pair <=
  ``rate_max_rad_s`` + the attitude tracker's 0.3 rad/s, yaw rate <= ``yaw_rate_max``,
  throttle within the thrust limits mapped through the measured hover throttle.
- ``setpoint_time``: its time is on the genuine timeline (at most 0.2 s ahead of the
  newest genuine ATTITUDE: the clock map's 0.15 s tolerance + a tick; at most 1 s behind).
- ``law_input``: every law input the daemon logged (tlog ``ibvs_in``) has the attitude
  and rates of a genuine or plausible delivered ATTITUDE, never of an invalid one.
- ``frame_age``: every law tick's frame latency (tlog ``ibvs``) is within [-5 ms,
  ``target_lost_max_s`` + 50 ms]: no frame with an absurd timestamp was used.
- ``recovery``: after each burst either the daemon still servoes and the ground-truth
  error to xi* is back below :data:`RECOVER_M` for :data:`BACK_S` within
  :data:`RECOVER_S` (the next burst starts once it is), or it left SERVO for FAILSAFE /
  PASSIVE with a named reason, sent no setpoint after it and the vehicle is out of
  OFFBOARD :data:`HELD_S` later.

A check that cannot be evaluated (the daemon not servoing when a burst starts, the
ground truth ending early, no tlog) is counted in ``skipped``, never passed.
"""

from __future__ import annotations

import math
import re
import subprocess
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from companion.daemon.attitude import AttitudeTracker
from companion.daemon.config import load_run_config
from companion.link.autopilot import ThrustMap
from sim_bridge.serve_process import child_env, start_serve, stop_process
from tests.daemon_harness import (
    ROOT,
    XI_STAR,
    Flight,
    daemon_command,
    read_truth,
    serve_config,
    tlog_messages,
)
from tests.fuzz_live import Burst as Burst
from tests.fuzz_live import MavlinkProxy, MjpegProxy, f32

RECOVER_M = 0.15  # the fault matrix's settling band (fault-free flight: < 0.10 m)
#: autopilot seconds after a burst to be back within RECOVER_M (for BACK_S): the
#: fault-free flight's settling time from 2.7 m (about 17 s, tests/fault_matrix_rows.py),
#: rounded up; the next burst starts as soon as the vehicle is back
RECOVER_S = 20.0
BACK_S = 1.0
P0_W_M = (-3.1, 0.05, -3.05)  # 0.12 m from xi* (-3, 0, -3): the daemon holds the pose
HELD_S = 2.0  # after a failsafe the vehicle is out of OFFBOARD this long after it
PRODUCT = ("link.attitude_stale_s=0.2",)  # the product default (the harness sets 0.8)
SLACK = 1e-5  # float32 rounding of the wire values


@dataclass
class Report:
    seed: int
    run: Counter[str] = field(default_factory=Counter)
    skipped: Counter[str] = field(default_factory=Counter)
    failures: list[str] = field(default_factory=list)
    hazards: list[str] = field(default_factory=list)  # not recovered after plausible values
    outcomes: list[str] = field(default_factory=list)
    fuzzed: Counter[str] = field(default_factory=Counter)
    frames: Counter[str] = field(default_factory=Counter)
    delivered: Counter[str] = field(default_factory=Counter)
    setpoints: int = 0
    law_inputs: int = 0
    law_inputs_in_bursts: int = 0  # law steps on inputs received during a burst
    max_err_m: list[float] = field(default_factory=list)
    stdout: str = ""

    def check(self, name: str, ok: bool, what: str) -> None:
        self.run[name] += 1
        if not ok:
            self.failures.append(f"{name}: {what}")

    def summary(self) -> dict[str, Any]:
        return {"seed": self.seed, "checks_run": sum(self.run.values()),
                "checks_skipped": sum(self.skipped.values()), "failures": len(self.failures),
                "hazards": self.hazards,
                "run": dict(self.run), "skipped": dict(self.skipped),
                "outcomes": self.outcomes, "attitude_fuzzed": dict(self.fuzzed),
                "frames": dict(self.frames), "delivered": dict(self.delivered),
                "setpoints": self.setpoints, "law_inputs": self.law_inputs,
                "law_inputs_in_bursts": self.law_inputs_in_bursts,
                "burst_max_err_m": [round(e, 3) for e in self.max_err_m]}


def fly(tmp: Path, seed: int, bursts: tuple[tuple[str, float], ...] = (("all", 0.5),),
        burst_s: float = 3.0, settle_s: float = 1.0, speed: float = 1.0,
        engage_timeout_s: float = 30.0, plausible: bool = True) -> Report:
    """One flight; ``bursts``: (what, share hit) in order, ``burst_s`` each, the first
    ``settle_s`` after SERVO, each followed by a ``RECOVER_S`` window. ``plausible``:
    the bursts include plausible wrong values (:class:`tests.fuzz_live.Burst`); a burst
    after which the daemon neither recovers nor fails safe is then a known hazard
    (``hazards``, with its figures), not a failure, since nothing can tell such values
    from genuine ones; without them it is a failure."""
    tmp.mkdir(parents=True, exist_ok=True)
    rep = Report(seed)
    mav = MavlinkProxy(seed)
    cam = MjpegProxy(mav, seed)
    cfg = serve_config(tmp, "px4", extra={"initial": {"p_W_m": list(P0_W_M)}})
    sched: list[Burst] = []
    alive: dict[int, bool] = {}
    # the daemon starts first and waits for the emulator's heartbeat: on a loaded machine
    # the emulator's start (its camera process) took over the default 10 s
    cmd = daemon_command("px4", mav.daemon_url, cam.url, tmp / "companion.tlog", 600.0,
                         daemon_set=(*PRODUCT, "link.connect_timeout_s=60"))
    out = tmp / "daemon.txt"
    serve = None
    # the daemon first: it boots while the emulator does, and waits for its heartbeat
    with open(out, "w") as log:
        d = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, text=True,
                             env=child_env(), cwd=tmp)
        try:
            serve = start_serve([str(cfg), "--autopilot", "px4", "--url", mav.emulator_url,
                                 "--speed", str(speed), "--mjpeg-port", "0", "--truth-log",
                                 str(tmp / "truth.csv"), "--status",
                                 str(tmp / "status.json")], cwd=tmp, ready_timeout_s=30.0)
            cam.upstream = serve.camera_url
            t_wall = time.monotonic()
            wall_max_s = engage_timeout_s + 2.0 * len(bursts) * (burst_s + RECOVER_S) / speed
            back: float | None = None  # since when the live error is within RECOVER_M
            while d.poll() is None:
                time.sleep(0.05)
                t, tr = mav.log.genuine_t_s, transitions(out.read_text())
                t_servo = next((a for a, _, dst, _ in tr if dst == "SERVO"), None)
                left = next((a for a, src, _, _ in tr if src == "SERVO"), None)
                if t_servo is None:
                    if time.monotonic() - t_wall > engage_timeout_s:
                        break
                    continue
                if sched and t >= sched[-1].t1_s and len(alive) < len(sched):
                    alive[len(sched) - 1] = d.poll() is None
                if time.monotonic() - t_wall > wall_max_s:
                    break  # the emulator's time stopped: the windows are judged as they are
                if left is not None:  # failed safe: the rest of the bursts is skipped
                    if t >= left + HELD_S + 0.5 and (not sched or t >= sched[-1].t1_s):
                        break
                    continue
                if not sched:
                    due = t >= t_servo + settle_s
                elif t < sched[-1].t1_s:
                    due = False  # in a burst
                else:  # the next burst once the vehicle is back (or the window is over)
                    back = (back if back is not None else t) if _live_err(mav) < RECOVER_M \
                        else None
                    due = (back is not None and t - back >= BACK_S + 0.2) or \
                        t >= sched[-1].t1_s + RECOVER_S + 0.5
                if due:
                    if len(sched) == len(bursts):
                        break
                    what, p = bursts[len(sched)]
                    sched.append(Burst(what, t, t + burst_s, p, plausible))
                    mav.bursts = list(sched)
                    back = None
        finally:
            rc = stop_process(d, 10.0)
            time.sleep(0.3)
            if serve is not None:
                serve.stop()
            cam.close()
            mav.close()
    f = Flight(tmp, rc, out.read_text(), serve.output() if serve else "", {})
    f.truth, f.modes = read_truth(tmp / "truth.csv")
    rep.stdout = f.stdout
    _check(rep, f, mav, sched, alive, len(bursts))
    return rep


def _live_err(mav: MavlinkProxy) -> float:
    p = mav.log.p_W_m
    return math.inf if p is None else float(np.linalg.norm(np.subtract(p, XI_STAR)))


def _check(rep: Report, f: Flight, mav: MavlinkProxy, sched: list[Burst],
           alive: dict[int, bool], n_planned: int) -> None:
    lg = mav.log
    rep.fuzzed, rep.frames = Counter(lg.mutations), Counter(lg.frames)
    rep.delivered = Counter(d.label for d in lg.delivered)
    rep.setpoints = len(lg.setpoints)
    rep.check("exit", f.rc == 0 and "Traceback" not in f.stdout,
              f"exit code {f.rc}; {f.stdout[-800:]}")
    rc = load_run_config(ROOT / "configs" / "daemon" / "emulator_px4.yaml")
    lim = rc.controller.limits
    m = re.search(r"hover throttle measured ([0-9.]+)", f.stdout)
    # setpoints: finite and within the configured limits
    corr = AttitudeTracker.__dataclass_fields__["max_correction_rad_s"].default
    tm = ThrustMap.__dataclass_fields__
    if m is None:
        rep.skipped["setpoint"] += max(1, len(lg.setpoints))
    else:
        h = float(m.group(1))
        lo = max(tm["throttle_min"].default, lim.thrust_min_over_hover * h) - SLACK
        hi = min(tm["throttle_max"].default, lim.thrust_max_over_hover * h) + SLACK
        for s in lg.setpoints:
            vals = (*s.rates, s.thrust)
            ok = all(math.isfinite(v) for v in vals) and \
                math.hypot(s.rates[0], s.rates[1]) <= lim.rate_max_rad_s + corr + SLACK and \
                abs(s.rates[2]) <= lim.yaw_rate_max_rad_s + SLACK and lo <= s.thrust <= hi
            rep.check("setpoint", ok, f"{s} (rates <= {lim.rate_max_rad_s} + {corr}, yaw <= "
                      f"{lim.yaw_rate_max_rad_s}, throttle in [{lo:.4f}, {hi:.4f}])")
    for s in lg.setpoints:
        dt = s.time_boot_ms * 1e-3 - s.genuine_t_s
        if s.genuine_t_s < 0:
            rep.skipped["setpoint_time"] += 1
            continue
        rep.check("setpoint_time", -1.0 <= dt <= 0.2,
                  f"setpoint at {s.time_boot_ms} ms, newest genuine ATTITUDE "
                  f"{s.genuine_t_s:.3f} s")
    _check_tlog(rep, f, mav, rc.daemon.machine.target_lost_max_s)
    _check_bursts(rep, f, mav, sched, alive)
    for k in range(len(sched), n_planned):  # after a failsafe (or never engaged)
        rep.skipped["alive"] += 1
        rep.skipped["recovery"] += 1
        rep.outcomes.append(f"burst {k}: not flown (the daemon was not servoing)")


def _check_tlog(rep: Report, f: Flight, mav: MavlinkProxy, lost_s: float) -> None:
    path = f.out / "companion.tlog"
    if not path.is_file():
        rep.skipped["law_input"] += 1
        rep.skipped["frame_age"] += 1
        return
    ok_keys = {d.values for d in mav.log.delivered if d.label != "invalid"}
    bad = {d.values: d.why for d in mav.log.delivered if d.label == "invalid"}
    for x in tlog_messages(path, {"DEBUG_FLOAT_ARRAY"}):
        v = [f32(a) for a in x.data]
        if x.array_id == 2:  # ibvs_in: rpy [2:5], omega [5:8]
            rep.law_inputs += 1
            rep.law_inputs_in_bursts += mav.burst_at(x.time_usec * 1e-6) is not None
            k = tuple(v[2:8])
            rep.check("law_input", k in ok_keys and k not in bad,
                      f"law input at {x.time_usec} us: rpy/omega {k} "
                      + (f"from an invalid ATTITUDE ({bad[k]})" if k in bad else
                         "not from any delivered ATTITUDE"))
        elif x.array_id == 1:  # ibvs: latency_s [51]
            rep.check("frame_age", -0.005 <= v[51] <= lost_s + 0.05,
                      f"law tick at {x.time_usec} us used a frame {v[51]:.3f} s old")


def _check_bursts(rep: Report, f: Flight, mav: MavlinkProxy, sched: list[Burst],
                  alive: dict[int, bool]) -> None:
    if not sched:  # never engaged: every per-burst check is skipped (by the caller)
        rep.outcomes.append("never servoed long enough for a burst")
        return
    tr = transitions(f.stdout)
    t, e = (f.truth.get("t_s", np.zeros(0)), f.err_m() if f.truth else np.zeros(0))
    for k, b in enumerate(sched):
        state = _phase_at(tr, b.t0_s)
        if state != "SERVO":
            rep.skipped["alive"] += 1
            rep.skipped["recovery"] += 1
            rep.outcomes.append(f"burst {k} {b.what}: not servoing at its start ({state})")
            continue
        if k in alive:
            rep.check("alive", alive[k], f"daemon not running at the end of burst {k}")
        else:
            rep.skipped["alive"] += 1
        win = (t >= b.t0_s) & (t <= (sched[k + 1].t0_s if k + 1 < len(sched)
                                     else b.t1_s + RECOVER_S))
        rep.max_err_m.append(float(e[win].max()) if win.any() else math.nan)
        end = sched[k + 1].t0_s if k + 1 < len(sched) else b.t1_s + RECOVER_S
        out = next(((ts, dst, why) for ts, src, dst, why in tr
                    if src == "SERVO" and ts >= b.t0_s - 1e-3), None)
        t_back = _back_at(t, e, b.t1_s, min(end, out[0] if out else math.inf))
        if t_back is not None:  # back while still servoing
            rep.check("recovery", True, "")
            rep.outcomes.append(f"burst {k} {b.what}: recovered {t_back - b.t1_s:.1f} s "
                                f"after it (max error {rep.max_err_m[-1]:.3f} m)")
            continue
        if out is not None and out[0] <= end:
            ts, dst, why = out
            late = [s for s in mav.log.setpoints if s.time_boot_ms * 1e-3 > ts + 0.03]
            after = [mo for tt, mo in zip(t, f.modes, strict=True) if tt >= ts + HELD_S]
            held = bool(after) and after[0] != "OFFBOARD"
            rep.check("recovery", dst in ("FAILSAFE", "PASSIVE") and bool(why.strip())
                      and not late and held,
                      f"burst {k}: SERVO -> {dst} ({why!r}) at {ts:.2f}; {len(late)} "
                      f"setpoints after; mode {HELD_S} s later {after[:1]}")
            rep.outcomes.append(f"burst {k} {b.what}: failed safe at t={ts:.2f} ({why})")
            continue
        if t.size == 0 or t[-1] < end:
            rep.skipped["recovery"] += 1
            rep.outcomes.append(f"burst {k} {b.what}: ground truth ends before the window")
            continue
        what = (f"burst {k} {b.what}: still servoing but not within {RECOVER_M} m for "
                f"{BACK_S} s in the {end - b.t1_s:.1f} s after it (max error "
                f"{rep.max_err_m[-1]:.3f} m, at the end {e[t <= end][-1]:.3f} m)")
        if b.plausible:  # a known hazard: counted as run, listed with its figures
            rep.run["recovery"] += 1
            rep.hazards.append(what)
        else:
            rep.check("recovery", False, what)
        rep.outcomes.append(f"burst {k} {b.what}: NOT recovered")


def _back_at(t: np.ndarray, e: np.ndarray, t1: float, end: float) -> float | None:
    """The first time in [t1, end - BACK_S] from which the error stays below RECOVER_M
    for BACK_S (ground truth), or None."""
    for i in np.flatnonzero((t >= t1) & (t <= end - BACK_S) & (e < RECOVER_M)):
        seg = (t >= t[i]) & (t <= t[i] + BACK_S)
        if e[seg].max() < RECOVER_M:
            return float(t[i])
    return None


def transitions(stdout: str) -> list[tuple[float, str, str, str]]:
    """(t_s, src, dst, reason) of the daemon's ``t=T SRC -> DST: reason`` lines."""
    pat = re.compile(r"^companion: t=([0-9.]+) (\w+) -> (\w+): (.*)$", re.M)
    return [(float(a), b, c, d) for a, b, c, d in pat.findall(stdout)]


def _phase_at(tr: list[tuple[float, str, str, str]], t_s: float) -> str:
    ph = "START"
    for ts, _, dst, _ in tr:
        if ts <= t_s:
            ph = dst
    return ph
