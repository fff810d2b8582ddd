"""`companion tune CONFIG --out FILE`: the scene-normalised gains for the user's desired
image (docs/derivation.md section 10), checked in simulation against latency and jitter,
drag, hover-thrust error, noise and a steady wind, with the margins printed; the written
config carries the designed gains and the monitors' thresholds explicitly (what was
checked is what flies).

The scene: the config's world sections when it has them (a ``sim-bridge simulate``
scenario), else the plant and sensing of ``configs/realistic.yaml`` with the config's
target (``controller.desired.marks_W_m`` / ``normal_W``) and mass, starting from
:data:`sim_bridge.scenes`' default offset scaled by the set point's distance. Each check
is flown through the daemon's own tick with the monitors on
(:func:`sim_bridge.scenes.fly`); the margin is ``min(0.10 m / e(60 s), 0.03 m /
e(120 s))``: above 1 passes the issue's bounds, and a failsafe is a margin of 0.
"""

from __future__ import annotations

import copy
import math
import sys
import textwrap
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import yaml

from companion.config import TuningConfig, load_controller
from companion.configtools import ConfigError, load_yaml
from companion.ibvs.normalise import M3_at_set_point
from sim_bridge.scenes import (
    BOUND_60_M,
    BOUND_120_M,
    DOWNWARD_START_OFFSET_PER_M,
    FORWARD_START_OFFSET_PER_M,
    REALISTIC,
    SceneResult,
    fly_many,
)
from sim_bridge.simulate import load_scenario

WORLD = ("vehicle", "target", "initial", "sensing", "wind")


@dataclass(frozen=True)
class Check:
    """A stress case: changes to the scenario's sections (``section.key`` -> value, a
    value ``("x", f)`` multiplies the scene's own)."""

    name: str
    changes: tuple[tuple[str, Any], ...] = ()


CHECKS = (
    Check("nominal"),
    Check("latency 60 ms + U(0, 200 ms) jitter, 10 % frames lost",
          (("sensing.camera_latency_s", 0.06), ("sensing.camera_latency_jitter_s", 0.2),
           ("sensing.frame_drop_prob", 0.1))),
    Check("drag x2", (("vehicle.drag_1_s", ("x", 2.0)),)),
    Check("hover thrust +20 %", (("simulation.hover_thrust_error", 0.2),)),
    # sinking side: issue 11's -20 %, which the in-flight hover estimate absorbs
    # (companion.daemon.hover_adapt; the sweep of configs/realistic.yaml converges to -25 %,
    # the sink monitor hands over from -30 %: docs/figures/sweep_realistic.txt)
    Check("hover thrust -20 %", (("simulation.hover_thrust_error", -0.2),)),
    Check("noise x3 (bearings, gyro)", (("sensing.feature_noise_rad", ("x", 3.0)),
                                        ("sensing.gyro_noise_rad_s", ("x", 3.0)))),
    Check("steady wind 3 m/s across", (("wind.mean_W_m_s", "across"),)),
)


@dataclass(frozen=True)
class TuneResult:
    config: dict[str, Any]  # the written config (designed gains, thresholds explicit)
    summary: str  # the design and the checks, as printed
    margins: dict[str, float]


def _scene(cfg: dict[str, Any], tuning: TuningConfig) -> dict[str, Any]:
    """The scenario flown: the config's controller with the normalised design, in its
    own world or the realistic one around its target."""
    d = copy.deepcopy(cfg)
    ctl = d["controller"]
    ctl.pop("gains", None)
    ctl["tuning"] = asdict(tuning)
    if all(k in d for k in ("vehicle", "target", "initial")):
        return d
    base = load_yaml(REALISTIC)
    des = ctl.get("desired", {})
    if des.get("marks_W_m") is None or des.get("xi_star_W_m") is None:
        raise ConfigError("<tune>", "controller.desired", "tune needs the target's marks "
                          "(marks_W_m) and the set point (xi_star_W_m) to simulate the scene")
    n = np.asarray(des["normal_W"], dtype=float)
    xs = np.asarray(des["xi_star_W_m"], dtype=float)
    marks = np.asarray(des["marks_W_m"], dtype=float)
    dist = float(np.mean((marks - xs) @ n))
    if abs(n[2]) > 0.7:
        off = np.asarray(DOWNWARD_START_OFFSET_PER_M) * dist
    else:  # the forward offset, turned to the normal's heading
        c, s = n[0] / math.hypot(n[0], n[1]), n[1] / math.hypot(n[0], n[1])
        fx, fy, fz = FORWARD_START_OFFSET_PER_M
        off = np.array([c * fx - s * fy, s * fx + c * fy, fz]) * dist
    for sec in WORLD:
        if sec in base:
            d[sec] = copy.deepcopy(base[sec])
    d["vehicle"]["mass_kg"] = ctl["vehicle_mass_kg"]
    d["target"] = {"marks_W_m": marks.tolist(), "normal_W": n.tolist()}
    d["initial"] = {"p_W_m": (xs + off).tolist(), "euler_deg": [0.0, 0.0, 0.0]}
    d["simulation"] = {**base.get("simulation", {}), **d.get("simulation", {})}
    return d


def _apply(d: dict[str, Any], ch: Check) -> dict[str, Any]:
    out = copy.deepcopy(d)
    for key, v in ch.changes:
        sec, name = key.split(".")
        node = out.setdefault(sec, {})
        if v == "across":  # horizontal, perpendicular to the target normal
            n = np.asarray(out["target"]["normal_W"], dtype=float)
            h = np.array([-n[1], n[0], 0.0]) if math.hypot(n[0], n[1]) > 0.3 else \
                np.array([0.0, 1.0, 0.0])
            v = (3.0 * h / np.linalg.norm(h)).tolist()
        elif isinstance(v, tuple):
            from sim_bridge.world_config import load_world

            w = load_world(out)
            v = v[1] * float(getattr(getattr(w, sec), name))
        node[name] = v
    return out


def margin(r: SceneResult) -> float:
    """``min(0.10 / e(60 s), 0.03 / e(120 s))``; 0 on a failsafe or a fault; a run
    shorter than 60 s: ``0.10 / e`` at its end (an indication only)."""
    if r.failsafe_monitor is not None or r.fault is not None:
        return 0.0
    ratios = [b / max(e, 1e-9) for t, b in ((60.0, BOUND_60_M), (120.0, BOUND_120_M))
              if (e := r.error_at_m.get(t)) is not None]
    return min(ratios) if ratios else BOUND_60_M / max(r.final_error_m, 1e-9)


def tune(config: str, duration_s: float = 120.0, jobs: int = 1,
         progress: Callable[[str], None] | None = None) -> TuneResult:
    """Design the normalised gains for ``config``'s desired image, check them (the
    :data:`CHECKS`) and return the config to write."""
    raw = load_yaml(config)
    if "controller" not in raw:
        raise ConfigError(config, "controller", "required section missing")
    tun = load_controller(raw).tuning or TuningConfig()
    d = _scene(raw, tun)
    d.setdefault("simulation", {})["duration_s"] = duration_s
    scen = load_scenario(d)
    ctl = scen.controller
    sp = scen.session_params()  # the daemon's, as the checks fly it
    fs, hg = sp.failsafe, sp.heading_gains
    heading = "the autopilot's" if hg is None else \
        f"k_p = {hg.correction_gain_1_s:.4g} 1/s, k_i = {hg.bias_gain_1_s2:.4g} 1/s^2"
    g = ctl.control_gains
    sc = ctl.desired_scales
    rho0, _ = ctl.initial_estimates()
    M3 = M3_at_set_point(sc.Q_star, g.k1, rho0, ctl.law_params().coeffs)
    c3 = g.k3 + g.kappa0 * float(np.linalg.eigvalsh(M3 @ M3.T)[-1])
    lines = [f"scene: lambda(Q*) = {sc.lambda_min_Q:.4g} .. {sc.lambda_max_Q:.4g}, "
             f"lambda_max(Q0*) = {sc.lambda_max_Q0:.4g}, rho0 = m l = {rho0:.4g} kg m",
             f"gains: k1 = {g.k1:.6g} (k1 lambda_min(Q*) = {g.k1 * sc.lambda_min_Q:.3g} 1/s),"
             f" k2 = {g.k2:.6g}, k3 = {g.k3:.6g}, kappa0 = {g.kappa0:.6g} (inner rate "
             f"{c3:.3g} 1/s), kappa_rho = {g.kappa_rho:g}, kappa_a = {g.kappa_a:g}",
             f"observer: {ctl.observer_gains.design}, bandwidth "
             f"{ctl.observer_gains.bandwidth_rad_s:.4g} rad/s; heading filter: {heading}",
             f"monitors: delta1_max = {fs.delta1_max:.4g}; sigma_min per session "
             f"{fs.sigma_min_over_engage:g} x lambda_min(Q) at engage, within "
             f"[{fs.sigma_min_floor or 0.0:.4g}, {fs.sigma_min:.4g}]",
             "", f"| check ({duration_s:g} s, monitors on) | 60 s m | 120 s m | end m | "
             "failsafe | margin |", "|---|---|---|---|---|---|"]
    cases = [(ch.name, _apply(d, ch), None) for ch in CHECKS]
    results = fly_many(cases, jobs, progress)
    margins = {}
    for r in results:
        m = margin(r)
        margins[r.name] = m
        e60, e120 = r.error_at_m.get(60.0), r.error_at_m.get(120.0)
        fs_txt = "none" if r.failsafe_monitor is None else \
            f"{r.failsafe_monitor} at {r.failsafe_t_s:.2f} s"
        lines.append(f"| {r.name} | {'-' if e60 is None else f'{e60:.4f}'} | "
                     f"{'-' if e120 is None else f'{e120:.4f}'} | {r.final_error_m:.4f} | "
                     f"{fs_txt} | {m:.2f} |")
    out = copy.deepcopy(raw)
    out["controller"].pop("tuning", None)
    out["controller"]["gains"] = {k: float(v) for k, v in asdict(g).items()}
    if ctl.observer_gains.design == "pole_placement":  # the bandwidth the design chose
        obs = out["controller"].setdefault("observer", {})
        obs["bandwidth_rad_s"] = float(ctl.observer_gains.bandwidth_rad_s)
    dm = out.setdefault("daemon", {})
    dm["failsafe"] = {**dm.get("failsafe", {}), "sigma_min": float(fs.sigma_min or 0.0),
                      "sigma_min_floor": float(fs.sigma_min_floor or 0.0),
                      "sigma_min_over_engage": float(fs.sigma_min_over_engage),
                      "delta1_max": float(fs.delta1_max or 0.0)}
    return TuneResult(out, "\n".join(lines), margins)


def write(res: TuneResult, path: str, source: str) -> None:
    """The tuned config, with the design and the margins as a comment header."""
    intro = textwrap.wrap(f"companion tune {source}: the normalised gains of this desired "
                          "image (docs/derivation.md section 10), written explicitly with the "
                          "monitors' thresholds; re-run tune when the desired image, the mass "
                          "or the target change.", 88)
    head = "\n".join(f"# {ln}" if ln else "#" for ln in [*intro, *res.summary.splitlines()])
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(head + "\n" + yaml.safe_dump(res.config, sort_keys=False))


def main_tune(config: str, out: str, duration_s: float, jobs: int) -> int:
    """The CLI's body: tune, print, write; 0 when every check has a margin above 1."""
    res = tune(config, duration_s, jobs, lambda m: print(m, file=sys.stderr, flush=True))
    print(res.summary)
    write(res, out, config)
    print(f"wrote {out}")
    return 0 if all(m > 1.0 for m in res.margins.values()) else 1
