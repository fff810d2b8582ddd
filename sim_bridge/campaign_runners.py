"""What a campaign's worker runs: one task of cases through the product's one simulation
path, the daemon's own tick (``companion.daemon.lawrun``), and the metrics it keeps.

Runners:

- ``simulate``: :func:`sim_bridge.simulate.run` per case (the scenario's plant, sensing,
  noise and wind; attitude tracking; the failsafe monitors, a trip ends the run as it
  ends a flight), summarised by :func:`sim_bridge.sim_metrics.compute_metrics`.
- ``ideal_batch``: the basin's closed loop (:func:`run_batch`: ideal plant and sensing,
  the daemon's tick on a batch at ``ideal.rate_hz``) for the cases of a task at once;
  they differ only in their start (``initial.p_W_m``). The runs go on after a trip, so
  ``converged_monitors_off`` says what the law alone would have done.

A case that cannot be run (a bad value, a start behind the target) is a row with its
``error``; a bug of ours is a row reading ``internal error, please report: ...``. A task
therefore fails only when its worker dies, and is then run again whole.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from companion.configtools import ConfigError
from companion.daemon import lawrun
from companion.daemon.failsafe import MONITORS, FailsafeBatch
from companion.frames import R_WB_to_euler
from companion.ibvs.features import bearings_from_points, features_valid
from sim_bridge import plant
from sim_bridge.sim_metrics import ERROR_AT_TIMES_S, compute_metrics, position_error
from sim_bridge.simulate import Scenario, load_scenario, run, sim_hover_throttle
from sim_bridge.world_config import cross_check

if TYPE_CHECKING:
    from sim_bridge.campaign_spec import CampaignSpec, Case, Task

Array = NDArray[np.float64]

# metric name -> column type ("float", "bool", "str"; null where it does not apply)
METRICS: dict[str, dict[str, str]] = {
    "simulate": {
        "converged": "bool", "final_position_error_m": "float",
        "max_position_error_m": "float", "settle_time_s": "float",
        **{f"error_at_{t:g}s_m": "float" for t in ERROR_AT_TIMES_S},
        "final_image_error": "float", "observer_error_final": "float",
        "max_body_rate_rad_s": "float", "min_thrust_N": "float", "max_thrust_N": "float",
        "duration_s": "float", "ended_by": "str", "failsafe": "str",
        "failsafe_monitor": "str", "failsafe_value": "float", "failsafe_t_s": "float",
        "error_at_failsafe_m": "float", "fault": "str"},
    "ideal_batch": {
        "converged": "bool", "converged_monitors_off": "bool", "valid": "bool",
        "final_position_error_m": "float", "failsafe_monitor": "str",
        "failsafe_t_s": "float", "error_at_failsafe_m": "float"},
}
BATCH_DEFAULT = {"simulate": 2, "ideal_batch": 320}  # cases per task
POSITION_KEYS = ("initial.p_W_m", *(f"initial.p_W_m[{i}]" for i in range(-3, 3)))
IDEAL_IGNORES = ("sensing.", "wind.", "vehicle.drag_1_s", "vehicle.rate_loop",
                 "vehicle.rate_tau_s", "vehicle.motor_tau_s", "initial.v_W_m_s")


@dataclass(frozen=True)
class IdealParams:
    """The ``ideal:`` section of a SPEC (runner ``ideal_batch``)."""

    rate_hz: float = 20.0  # the law's rate in the batch (ideal sensing)
    converged_error_m: float = 0.3  # final |xi - xi*| below this counts as converged

    def __post_init__(self) -> None:
        if not (self.rate_hz > 0 and self.converged_error_m > 0):
            raise ValueError("rate_hz and converged_error_m must be > 0")


@dataclass(frozen=True)
class CaseResult:
    case: int
    seed: int
    values: tuple[Any, ...]  # the axes' values
    metrics: tuple[Any, ...]  # in the SPEC's metrics order (None: does not apply)
    error: str | None = None  # why the case could not be run (its metrics are None)


@dataclass(frozen=True)
class TaskResult:
    task: int
    rows: tuple[CaseResult, ...]
    compute_s: float  # the worker's time on it (thread CPU time)


def run_task(spec: CampaignSpec, task: Task) -> TaskResult:
    """Run one task (pure: the same spec and task give the same rows on any worker)."""
    t0 = time.thread_time()
    if spec.runner == "ideal_batch":
        rows = _ideal_task(spec, task)
    else:
        rows = [_guarded(spec, c, _simulate_case) for c in task.cases]
    return TaskResult(task.index, tuple(rows), time.thread_time() - t0)


def _guarded(spec: CampaignSpec, case: Case, fn: Any) -> CaseResult:
    try:
        m = fn(spec, case)
    except (ConfigError, ValueError) as exc:
        return _failed(spec, case, str(exc))
    except Exception as exc:  # a bug of ours: a row that says so, not a dead campaign
        return _failed(spec, case, f"internal error, please report: {type(exc).__name__}: "
                       f"{exc}")
    return CaseResult(case.index, case.seed, case.values,
                      tuple(m.get(k) for k in spec.metrics))


def _failed(spec: CampaignSpec, case: Case, why: str) -> CaseResult:
    return CaseResult(case.index, case.seed, case.values, (None,) * len(spec.metrics),
                      why.splitlines()[0] if why else "failed")


def _simulate_case(spec: CampaignSpec, case: Case) -> dict[str, Any]:
    sc = load_scenario(spec.scenario_raw(case))
    res = run(sc)
    m = compute_metrics(res, sc.simulation.settle_threshold_m)
    at = None
    if res.failsafe_t_s is not None:
        err = position_error(res)
        at = float(err[int(np.searchsorted(res.t_s, res.failsafe_t_s, side="right")) - 1])
    out = {k: v for k, v in m.to_json().items() if k != "error_at_s"}
    out.update({f"error_at_{t:g}s_m": m.error_at_s.get(f"{t:g}") for t in ERROR_AT_TIMES_S})
    out["error_at_failsafe_m"] = at
    return out


def _ideal_task(spec: CampaignSpec, task: Task) -> list[CaseResult]:
    """The task's cases flown at once: one scenario (its first case's), each case's start."""
    try:
        sc = load_scenario(spec.scenario_raw(task.cases[0]))
    except (ConfigError, ValueError) as exc:
        return [_failed(spec, c, str(exc)) for c in task.cases]
    starts: list[tuple[Case, tuple[float, ...]]] = []
    rows: dict[int, CaseResult] = {}
    for c in task.cases:
        p = tuple(float(x) for x in spec.scenario_raw(c)["initial"]["p_W_m"])
        try:
            cross_check(replace(sc.world, initial=replace(sc.world.initial, p_W_m=p)),
                        spec.source)
            starts.append((c, p))
        except (ConfigError, ValueError) as exc:
            rows[c.index] = _failed(spec, c, str(exc))
    if starts:
        o = run_batch(sc, np.array([p for _, p in starts]), sc.simulation.duration_s,
                      spec.ideal.rate_hz)
        conv_law = o.final_error_m < spec.ideal.converged_error_m
        for i, (c, _) in enumerate(starts):
            code = int(o.trip_code[i])
            m = {"converged": bool(conv_law[i] and code == 0),
                 "converged_monitors_off": bool(conv_law[i]), "valid": bool(o.valid[i]),
                 "final_position_error_m": float(o.final_error_m[i]),
                 "failsafe_monitor": MONITORS[code - 1] if code else None,
                 "failsafe_t_s": float(o.trip_t_s[i]) if code else None,
                 "error_at_failsafe_m": float(o.error_at_trip_m[i]) if code else None}
            rows[c.index] = CaseResult(c.index, c.seed, c.values,
                                       tuple(m[k] for k in spec.metrics))
    return [rows[c.index] for c in task.cases]


@dataclass(frozen=True)
class BatchOutcome:
    """Per initial condition: the final position error (inf where the run broke down),
    whether the run stayed valid, and the failsafe the product's monitors raised (code 0:
    none, else 1 + index in ``companion.daemon.failsafe.MONITORS``), when, and the
    position error then. The runs go on after a trip, so the final error says what the
    law alone would have done."""

    final_error_m: Array
    valid: Array
    trip_code: Array
    trip_t_s: Array
    error_at_trip_m: Array


def run_batch(sc: Scenario, xi0_W_m: Array, duration_s: float,
              rate_hz: float) -> BatchOutcome:
    """Closed loop from many initial positions at once (ideal plant and sensing), through
    the daemon's tick (``companion.daemon.lawrun`` on a batch: law, attitude tracking,
    saturation, throttle map, failsafe monitors) at ``rate_hz``."""
    w = sc.world
    sc = replace(sc, controller=replace(sc.controller, rate_hz=rate_hz))
    sp = sc.session_params()
    vp = replace(w.vehicle, drag_1_s=0.0)
    hover_thr = sim_hover_throttle(w.vehicle)
    marks = w.target.marks_W_m
    B = xi0_W_m.shape[0]
    p = np.array(xi0_W_m, dtype=float)
    v = np.zeros((B, 3))
    R = np.broadcast_to(w.initial.R_WB, (B, 3, 3)).copy()
    T0 = sc.controller.hover_thrust_N
    xs = np.asarray(sc.controller.desired.xi_star_W_m, dtype=float)
    dt = 1.0 / rate_hz
    valid = np.ones(B, dtype=bool)
    gyro = np.zeros((B, 3))
    err_trip = np.full(B, np.nan)
    sess: lawrun.Session | None = None
    n = round(duration_s / dt)
    for k in range(n + 1):
        inp = lawrun.TickInput(k * dt, R_WB_to_euler(R), gyro,
                               bearings_from_points(marks, p, R), hover_thr, k == 0)
        f = lawrun.features(inp, sp, sess, check=False)
        valid &= features_valid(f)
        if sess is None:
            sess = lawrun.start(sp, inp, f)
        was = sess.fs.tripped.copy()  # type: ignore[union-attr]
        out, _, sess = lawrun.step(sp, sess, inp, f)
        assert out is not None  # a batch raises only on a bad time step
        sess, cmd = lawrun.command(sp, sess, inp, out)
        new = sess.fs.tripped & ~was  # type: ignore[union-attr]
        err_trip = np.where(new, np.linalg.norm(p - xs, axis=1), err_trip)
        om = np.where(valid[:, None], cmd.omega_sent_B_rad_s, 0.0)
        T = np.where(valid, plant.throttle_to_thrust_N(cmd.throttle, w.vehicle), T0)
        if k < n:
            p, v, R = plant.step_ideal_batch(p, v, R, om, T, dt, vp, n_sub=2)
        valid &= np.all(np.isfinite(p), axis=1) & np.all(np.isfinite(sess.law.filt.x),
                                                         axis=(1, 2))
    err = np.where(valid, np.linalg.norm(p - xs, axis=1), np.inf)
    assert sess is not None and isinstance(sess.fs, FailsafeBatch)
    return BatchOutcome(err, valid, sess.fs.code, sess.fs.tripped_at_s, err_trip)
