"""Metrics of a ``sim-bridge sitl-fly`` flight (edge: reads the flight's files): the keys of
``sim-bridge loopback``'s ``metrics.json`` by SITL truth, the errors at 10 / 30 / 60 /
120 s after the daemon took control, and the daemon's setpoint rate, latency and engage
time from its tlog (``companion analyze``'s reader)."""

from __future__ import annotations

import csv
import json
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from sim_bridge.emulator import Emulator


def write_truth(out: Path, rows: list[list[object]]) -> None:
    """``truth.csv`` in the emulator's columns (what loopback's metrics read)."""
    with open(out / "truth.csv", "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(Emulator.TRUTH_HEADER)
        w.writerows(rows)


def sitl_metrics(out: Path, autopilot: str, duration_s: float, rc: int, daemon_config: str,
                 bridge: dict[str, Any], control_mode: str,
                 checks: dict[str, Any] | None = None) -> dict[str, Any]:
    """``metrics.json``: loopback's keys by SITL truth, and the daemon's figures; with
    ``checks`` (sitl_daemon's "refusal" / "kill" records) what the vehicle did after each
    (:func:`after_event`)."""
    from sim_bridge.loopback import _result

    controller = yaml.safe_load(Path(daemon_config).read_text())["controller"]
    try:
        res = asdict(_result(out, autopilot, duration_s, rc, controller["desired"],
                             float(controller["vehicle_mass_kg"])))
    except (RuntimeError, KeyError, ValueError, IndexError, OSError) as exc:
        res = {"error": str(exc), "daemon_exit_code": rc}
    res.update(_daemon_figures(out))
    res["error_at_sitl_s"] = errors_at(out, np.asarray(controller["desired"]["xi_star_W_m"],
                                                        dtype=float), control_mode)
    res["bridge"] = bridge
    for name, rec in (checks or {}).items():
        if rec:
            t_ev = rec.get("t_requested_s") if name == "refusal" else rec.get("t_kill_s")
            res[name] = {**rec, **(after_event(out, float(t_ev)) if t_ev is not None
                                   else {})}
    (out / "metrics.json").write_text(json.dumps(res, indent=1, default=str))
    return res


def errors_at(out: Path, xi_star: np.ndarray, control_mode: str) -> dict[str, float]:
    """|xi - xi*| by SITL truth at 10 / 30 / 60 / 120 s after the daemon took control."""
    with open(out / "truth.csv", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    ctl = [r for r in rows if r["mode"] == control_mode]
    if not ctl:
        return {}
    t = np.array([float(r["t_s"]) for r in rows])
    p = np.array([[float(r[k]) for k in ("x_m", "y_m", "z_m")] for r in rows])
    t0, t1 = float(ctl[0]["t_s"]), float(ctl[-1]["t_s"])
    # a take-over servos from its first control row: `--duration S` ends S s later, just
    # after the last such row (rows every 20 ms, the mode from heartbeats): 0.5 s of slack
    return {f"{s:g}": float(np.linalg.norm(p[min(int(np.searchsorted(t, t0 + s)),
                                                 len(t) - 1)] - xi_star))
            for s in (10.0, 30.0, 60.0, 120.0) if t0 + s <= t1 + 0.5}


def _daemon_figures(out: Path) -> dict[str, Any]:
    """Setpoint rate, latency and engage time from the daemon's tlog / stdout."""
    fig: dict[str, Any] = {"setpoint_rate_hz": None, "latency_ms_p50": None,
                           "latency_ms_p95": None, "engage_time_s": None}
    tlog = out / "companion.tlog"
    if tlog.exists():
        from companion.logs.analyze_load import analyze_log

        try:
            s = analyze_log(tlog).summary
        except ValueError:
            s = None
        if s is not None and s.setpoints is not None:
            fig["setpoint_rate_hz"] = s.setpoints.rate_hz  # 1 / median interval
            fig["setpoint_mean_rate_hz"] = s.setpoints.mean_rate_hz
        if s is not None and s.ibvs is not None:
            fig.update(_ibvs_figures(s.ibvs))
    return fig


def _ibvs_figures(b: Any) -> dict[str, Any]:
    """Latency, the sink monitor's margin and the engage times from the daemon's IBVS
    summary (companion.logs.analyze_ibvs.IbvsSummary)."""
    fig: dict[str, Any] = {}
    if b.latency_ms is not None:
        fig["latency_ms_p50"] = b.latency_ms.p50
        fig["latency_ms_p95"] = b.latency_ms.p95
    if b.sink_deficit_m_s2 is not None:
        # how near the sink monitor came to tripping on this autopilot's estimator
        fig["sink_deficit_m_s2_p95"] = b.sink_deficit_m_s2.p95
        fig["sink_deficit_m_s2_max"] = b.sink_deficit_m_s2.max
    if b.sink_m_s is not None:
        fig["sink_m_s_max"] = b.sink_m_s.max
    tr = b.transitions
    ts = tr[0].t_autopilot_s if tr else None
    t0 = next((t.t_autopilot_s for t in tr if t.dst == "PRESTREAM"), None)
    t1 = next((t.t_autopilot_s for t in tr if t.dst == "SERVO"), None)
    if t0 is not None and t1 is not None:
        fig["engage_time_s"] = t1 - t0  # engage request -> servoing
    if ts is not None and t1 is not None:
        fig["start_to_servo_s"] = t1 - ts  # daemon up -> servoing
    fig["transitions"] = [f"{t.t_autopilot_s:.2f} {t.src} -> {t.dst}: {t.reason}"
                          for t in tr]
    return fig


def after_event(out: Path, t_event_s: float, watch_s: float = 10.0) -> dict[str, Any]:
    """What the vehicle did after a hand-over failure at ``t_event_s`` (autopilot time),
    by truth.csv: the modes seen (sitl-fly's heartbeats, 10 Hz) with their delay, and the
    height change (truth, up positive) within 1 / 5 / 10 s."""
    with open(out / "truth.csv", encoding="utf-8") as fh:
        rows = [r for r in csv.DictReader(fh)
                if t_event_s - 1.0 <= float(r["t_s"]) <= t_event_s + watch_s]
    if not rows:
        return {}
    t = np.array([float(r["t_s"]) for r in rows])
    z = np.array([float(r["z_m"]) for r in rows])
    i0 = min(int(np.searchsorted(t, t_event_s)), len(t) - 1)
    modes: list[str] = []
    for r in rows[i0:]:
        if not modes or not modes[-1].endswith(" " + r["mode"]):
            modes.append(f"{float(r['t_s']) - t_event_s:+.2f} s {r['mode']}")
    lost, gained = {}, {}
    for s in (1.0, 5.0, 10.0):
        dz = z[i0:][t[i0:] <= t_event_s + s] - z[i0]  # NED: + is down
        lost[f"{s:g}"], gained[f"{s:g}"] = float(dz.max()), float(-dz.min())
    return {"mode_at_event": rows[i0]["mode"], "modes_after": modes,
            "height_lost_max_m": lost, "height_gained_max_m": gained}
