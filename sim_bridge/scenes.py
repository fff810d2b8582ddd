"""The scene table of issue 11 (parts 2 and 4): the shipped defaults flown in many scenes.

Every scene is ``configs/realistic.yaml`` (its plant, sensing, controller and daemon
sections: the shipped defaults) with only the target, the desired pose, the start and
the named disturbance (hover-thrust error, steady wind) changed, flown through
:func:`sim_bridge.simulate.run` (the daemon's own tick, monitors on: a trip ends the run
as it ends a flight).

The bounds are the issue's "done when", written before any measurement: below
:data:`BOUND_120_M` at 120 s, below :data:`BOUND_60_M` at 60 s, no failsafe and no fault.
A row that exceeds them is a finding, never a reason to change a bound.

Geometry conventions (NED):

- *forward* camera: the marks on the vertical plane ``x = 0`` around ``(0, 0, -3)``,
  normal ``[1, 0, 0]``; the set point ``d`` m in front, ``(-d, 0, -3)``; the start is the
  realistic scene's offset ``(-1.5, -2, -1)`` m scaled by ``d / 3`` (the same image error
  at every distance), unless the row gives one.
- *downward* camera: the marks on the ground ``z = 0`` around the origin, normal
  ``[0, 0, 1]``; the set point ``(0, 0, -d)``; the start offset ``(1, -2, -1.5) d / 3``
  (lateral 2 and 1, depth 1.5, as the forward start, in the camera's axes).
"""

from __future__ import annotations

import argparse
import copy
import math
import os
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from companion.configtools import load_yaml, parse_overrides, parse_triple
from sim_bridge.sim_metrics import position_error
from sim_bridge.simulate import load_scenario, run

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
REALISTIC = os.path.join(REPO, "configs", "realistic.yaml")

#: issue 11 "done when": error at 120 s [m], at 60 s [m]; no failsafe, no fault
BOUND_120_M = 0.03
BOUND_60_M = 0.10
#: the times the table reports the error at [s]
REPORT_TIMES_S = (10.0, 30.0, 60.0, 120.0)
DURATION_S = 120.0

FORWARD_CENTRE_W_M = (0.0, 0.0, -3.0)
FORWARD_START_OFFSET_PER_M = (-0.5, -2.0 / 3.0, -1.0 / 3.0)  # x (depth), y, z per m of d
DOWNWARD_START_OFFSET_PER_M = (1.0 / 3.0, -2.0 / 3.0, -0.5)  # x, y, z (depth) per m of d


@dataclass(frozen=True)
class Scene:
    """One row: a target, a set point, a start and a disturbance."""

    name: str
    camera: str = "forward"  # forward | downward
    distance_m: float = 3.0  # set point's distance from the target plane
    size_m: float = 1.0  # side of the square target (or the polygon's diameter)
    marks: int = 4  # 4: a square of side size_m; else a regular polygon of diameter size_m
    start_offset_W_m: tuple[float, float, float] | None = None  # None: the scaled default
    yaw0_deg: float = 0.0
    hover_thrust_error: float = 0.01  # the realistic scene's 1 %
    wind_W_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    overrides: dict[str, Any] = field(default_factory=dict)  # dotted controller keys
    sensing: dict[str, Any] = field(default_factory=dict)  # replaces sensing.<key>


def target_marks(s: Scene) -> list[list[float]]:
    """The marks (NED, m) of a scene's target, in its plane around its centre."""
    if s.marks == 4:
        h = 0.5 * s.size_m
        uv = [(h, -h), (-h, -h), (-h, h), (h, h)]
    else:
        r = 0.5 * s.size_m
        uv = [(r * math.cos(2 * math.pi * i / s.marks + 0.3),
               r * math.sin(2 * math.pi * i / s.marks + 0.3)) for i in range(s.marks)]
    if s.camera == "forward":
        cx, cy, cz = FORWARD_CENTRE_W_M
        return [[cx, cy + u, cz + v] for u, v in uv]
    return [[u, v, 0.0] for u, v in uv]


def set_point_W_m(s: Scene) -> list[float]:
    if s.camera == "forward":
        cx, cy, cz = FORWARD_CENTRE_W_M
        return [cx - s.distance_m, cy, cz]
    return [0.0, 0.0, -s.distance_m]


def scenario_dict(s: Scene, base: dict[str, Any] | None = None) -> dict[str, Any]:
    """The scenario of a scene: ``base`` (default ``configs/realistic.yaml``) with the
    target, desired pose, start and disturbance replaced."""
    d = copy.deepcopy(base if base is not None else load_yaml(REALISTIC))
    if s.camera not in ("forward", "downward"):
        raise ValueError(f"camera must be forward or downward, got {s.camera!r}")
    normal = [1.0, 0.0, 0.0] if s.camera == "forward" else [0.0, 0.0, 1.0]
    marks = target_marks(s)
    xs = set_point_W_m(s)
    per_m = FORWARD_START_OFFSET_PER_M if s.camera == "forward" else \
        DOWNWARD_START_OFFSET_PER_M
    off = s.start_offset_W_m if s.start_offset_W_m is not None else \
        tuple(c * s.distance_m for c in per_m)
    d["target"] = {"marks_W_m": marks, "normal_W": normal}
    d["initial"] = {"p_W_m": [x + o for x, o in zip(xs, off, strict=True)],
                    "euler_deg": [0.0, 0.0, s.yaw0_deg]}
    d["controller"]["desired"] = {"normal_W": normal, "marks_W_m": marks, "xi_star_W_m": xs}
    d.setdefault("simulation", {})["hover_thrust_error"] = s.hover_thrust_error
    d["simulation"]["duration_s"] = DURATION_S
    if any(s.wind_W_m_s):
        d["wind"] = {"mean_W_m_s": list(s.wind_W_m_s)}
    d["sensing"] = {**d.get("sensing", {}), **s.sensing}
    return d


def default_scenes() -> list[Scene]:
    """The issue's table and the categories of its part 2 (see the module docstring)."""
    rows = [Scene("realistic.yaml as shipped (1 m, 3 m, hover +1 %)")]
    rows += [Scene(f"forward 1 m square, set point {d:g} m", distance_m=d)
             for d in (1.5, 2.0, 5.0, 8.0)]
    rows += [Scene(f"forward {sz:g} m square, set point {d:g} m", size_m=sz, distance_m=d)
             for sz, d in ((0.3, 1.5), (0.3, 3.0), (2.0, 3.0), (2.0, 8.0))]
    rows += [Scene(f"forward {n} marks (1.2 m polygon), set point 3 m", marks=n, size_m=1.2)
             for n in (3, 5, 8)]
    rows += [Scene(f"downward 1 m pad, {d:g} m above, hover {e:+.0%}", camera="downward",
                   distance_m=d, hover_thrust_error=e)
             for d in (2.0, 5.0) for e in (0.01, -0.01, 0.2, -0.2)]
    rows += [
        Scene("forward, start yawed 30 deg", yaw0_deg=30.0),
        Scene("forward, start 5.8 m behind the set point", start_offset_W_m=(-5.8, 0.0, 0.0)),
        Scene("forward, hover +20 %", hover_thrust_error=0.2),
        Scene("forward, hover -20 %", hover_thrust_error=-0.2),
        Scene("forward, steady wind (2, 2, 0) m/s", wind_W_m_s=(2.0, 2.0, 0.0)),
        Scene("downward 2 m, steady wind (2, 2, 0) m/s", camera="downward", distance_m=2.0,
              wind_W_m_s=(2.0, 2.0, 0.0)),
    ]
    return rows


def design_scenes() -> list[Scene]:
    """The rows behind the heading filter's design choices (docs/derivation.md sections
    8 and 10), not part of the issue's table, all the 1 m square at 8 m: a yaw gyro bias
    of 0.001 rad/s with the image's integrator alone at the square-root rule (exponent
    0.5, the default) and at the white-noise gain (1), and with the bias from the
    autopilot's heading (the option: ``heading.autopilot_bias_time_s`` 120 s, exponent
    1); the option without a gyro bias; the autopilot's heading wandering by 2 deg over
    a minute (what both SITL EKFs' headings did after take-off, docs/sitl.md) with the
    option and with the defaults; and without the scene's roll/pitch bias."""
    option = {"heading.autopilot_bias_time_s": 120.0, "heading.fix_noise_exponent": 1.0}
    gyro = {"gyro_bias_rad_s": [0.0, 0.0, 0.001]}
    wander = {"attitude_error_std_deg": [0.0, 0.0, 2.0], "attitude_error_tau_s": 60.0}
    rows = [Scene(f"forward 1 m at 8 m, yaw gyro bias 0.001 rad/s, image's bias alone, "
                  f"gain exponent {e:g}", distance_m=8.0, sensing=gyro,
                  overrides={"heading.fix_noise_exponent": e}) for e in (0.5, 1.0)]
    rows.append(Scene("forward 1 m at 8 m, yaw gyro bias 0.001 rad/s, bias from the "
                      "autopilot's heading, gain exponent 1", distance_m=8.0, sensing=gyro,
                      overrides=option))
    rows.append(Scene("forward 1 m at 8 m, bias from the autopilot's heading, gain "
                      "exponent 1", distance_m=8.0, overrides=option))
    rows.append(Scene("forward 1 m at 8 m, autopilot heading wandering 2 deg (60 s), bias "
                      "from it, gain exponent 1", distance_m=8.0, sensing=wander,
                      overrides=option))
    rows.append(Scene("forward 1 m at 8 m, autopilot heading wandering 2 deg (60 s), "
                      "image's bias alone, gain exponent 0.5", distance_m=8.0, sensing=wander))
    rows.append(Scene("forward 1 m at 8 m, no roll/pitch bias", distance_m=8.0,
                      sensing={"attitude_bias_deg": [0.0, 0.0, 0.0]}))
    return rows


@dataclass(frozen=True)
class SceneResult:
    name: str
    error_at_m: dict[float, float | None]  # None: the run had ended (failsafe, fault)
    failsafe_monitor: str | None
    failsafe_t_s: float | None
    fault: str | None
    start_error_m: float
    wall_s: float
    final_error_m: float = math.nan  # at the run's end (a failsafe's time, if one tripped)
    # how far the vehicle went below the lower of its start and its set point [m]
    lowest_m: float = math.nan
    max_sink_m_s: float = math.nan  # fastest true descent (NED +z)
    max_deficit_m_s2: float = math.nan  # the sink monitor's largest window deficit

    @property
    def passed(self) -> bool:
        e60, e120 = self.error_at_m.get(60.0), self.error_at_m.get(120.0)
        return (self.failsafe_monitor is None and self.fault is None and e60 is not None
                and e120 is not None and e60 < BOUND_60_M and e120 < BOUND_120_M)


def fly(name: str, scenario: dict[str, Any], overrides: dict[str, Any] | None = None
        ) -> SceneResult:
    """Fly one scenario (a dict, as ``sim-bridge simulate`` reads) with its monitors on,
    for its ``simulation.duration_s``; the error at :data:`REPORT_TIMES_S`."""
    t0 = time.perf_counter()
    res = run(load_scenario(scenario, overrides or None))
    err = position_error(res)
    at: dict[float, float | None] = {}
    for tq in REPORT_TIMES_S:
        i = int(np.searchsorted(res.t_s, tq - 1e-9))
        at[tq] = float(err[i]) if i < len(err) and abs(res.t_s[i] - tq) < 0.05 else None
    z = res.p_W_m[:, 2]  # NED: down is +z
    floor_z = max(float(z[0]), float(res.xi_star_W_m[2]))
    dfc = res.sink_deficit_m_s2
    max_dfc = float(np.nanmax(dfc)) if dfc is not None and np.isfinite(dfc).any() else math.nan
    return SceneResult(name, at, res.failsafe_monitor, res.failsafe_t_s, res.fault,
                       float(err[0]), time.perf_counter() - t0, float(err[-1]),
                       max(0.0, float(z.max()) - floor_z), float(res.v_W_m_s[:, 2].max()),
                       max_dfc)


def fly_scene(s: Scene, base: dict[str, Any] | None = None) -> SceneResult:
    """Fly one scene for :data:`DURATION_S` with its monitors on."""
    return fly(s.name, scenario_dict(s, base), s.overrides)


def _fly_args(a: tuple[str, dict[str, Any], dict[str, Any] | None]) -> SceneResult:
    return fly(*a)


def fly_many(cases: Sequence[tuple[str, dict[str, Any], dict[str, Any] | None]],
             jobs: int = 1, progress: Callable[[str], None] | None = None
             ) -> list[SceneResult]:
    """Fly ``(name, scenario, overrides)`` cases (``jobs`` processes), in their order."""
    t0 = time.perf_counter()
    say = progress or (lambda m: None)
    out: list[SceneResult] = []
    if jobs <= 1:
        results = map(_fly_args, cases)
        for i, r in enumerate(results):
            out.append(r)
            say(_progress_line(i + 1, len(cases), r, t0))
        return out
    with ProcessPoolExecutor(max_workers=jobs) as ex:
        for i, r in enumerate(ex.map(_fly_args, cases)):
            out.append(r)
            say(_progress_line(i + 1, len(cases), r, t0))
    return out


def fly_scenes(scenes: Sequence[Scene], jobs: int = 1, base: dict[str, Any] | None = None,
               progress: Callable[[str], None] | None = None,
               seeds: Sequence[int] = (0,)) -> list[SceneResult]:
    """Fly every scene at every noise seed (``jobs`` processes), seed by seed in the
    scenes' order; a row's name carries its seed unless the only seed is 0."""
    cases = []
    for seed in seeds:
        for s in scenes:
            d = scenario_dict(s, base)
            d["simulation"]["seed"] = seed
            name = s.name if list(seeds) == [0] else f"{s.name}, seed {seed}"
            cases.append((name, d, s.overrides))
    return fly_many(cases, jobs, progress)


def _progress_line(i: int, n: int, r: SceneResult, t0: float) -> str:
    return (f"[{i}/{n}, {time.perf_counter() - t0:.0f} s] {r.name}: "
            f"{'PASS' if r.passed else 'FAIL'}")


def _fmt(x: float | None, spec: str = ".4f") -> str:
    """A figure, or "-" where there is none (None: the run had ended; NaN: the sink
    monitor had no full window before the run ended)."""
    return "-" if x is None or math.isnan(x) else format(x, spec)


def table(results: Sequence[SceneResult]) -> str:
    """The results as a markdown table, with the bounds and a count."""
    lines = [f"bounds (issue 11, done when): error < {BOUND_60_M} m at 60 s and < "
             f"{BOUND_120_M} m at 120 s, no failsafe, no fault; shipped defaults of "
             f"configs/realistic.yaml, monitors on",
             "",
             "| scene | start error m | " + " | ".join(f"{t:g} s" for t in REPORT_TIMES_S)
             + " | failsafe | below start/goal m | sink max m/s | deficit max m/s^2 "
             "| result |",
             "|---|---|" + "---|" * len(REPORT_TIMES_S) + "---|---|---|---|---|"]
    for r in results:
        fs = "none"
        if r.failsafe_monitor is not None:
            fs = f"{r.failsafe_monitor} at {r.failsafe_t_s:.2f} s"
        elif r.fault is not None:
            fs = f"fault: {r.fault}"
        lines.append(f"| {r.name} | {r.start_error_m:.2f} | "
                     + " | ".join(_fmt(r.error_at_m[t]) for t in REPORT_TIMES_S)
                     + f" | {fs} | {r.lowest_m:.2f} | {r.max_sink_m_s:.2f} | "
                     f"{_fmt(r.max_deficit_m_s2, '.2f')} | {'PASS' if r.passed else 'FAIL'} |")
    n_pass = sum(r.passed for r in results)
    lines += ["", f"{n_pass} / {len(results)} rows pass"]
    return "\n".join(lines)


def seeds_jobs_parser(description: str, seeds: str, jobs: int) -> argparse.ArgumentParser:
    """A benchmark's parser with ``--seeds`` (noise seeds, comma-separated: read them
    with :func:`parse_seeds`) and ``--jobs`` (processes), at the given defaults."""
    ap = argparse.ArgumentParser(description=description,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default=seeds, help="noise seeds, comma-separated (each "
                    "run flown at each)")
    ap.add_argument("--jobs", type=int, default=jobs)
    return ap


def parse_seeds(text: str) -> list[int]:
    """``"0,1,2"`` -> ``[0, 1, 2]``."""
    return [int(x) for x in text.split(",")]


def bench_main(argv: Sequence[str] | None = None) -> int:
    """``benchmarks/bench_scenes.py [--jobs N] [--only SUBSTRING ...] [--seeds 0,1,2]
    [--design]``: fly
    the table and print it (progress on stderr; the shipped table is seed 0)."""
    ap = seeds_jobs_parser(__doc__.splitlines()[0], "0", 1)
    ap.add_argument("--only", action="append", default=[],
                    help="the rows whose name contains this (repeated: any of them)")
    ap.add_argument("--design", action="store_true",
                    help="the heading filter's design rows instead of the issue's table")
    ap.add_argument("--attitude-bias-deg", default="",
                    help="ROLL,PITCH,YAW: the autopilot's attitude error (its level and "
                    "the camera mount's) for every row, instead of configs/realistic.yaml's")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a dotted controller key for every row (YAML value), e.g. "
                    "heading.tilt_offset_prior_deg=0")
    a = ap.parse_args(argv)
    try:
        extra = parse_overrides(a.set)
    except ValueError as exc:
        ap.error(f"--set needs KEY=VALUE, got {str(exc)!r}")
    sensing: dict[str, Any] = {}
    if a.attitude_bias_deg:
        try:
            sensing["attitude_bias_deg"] = list(parse_triple(a.attitude_bias_deg,
                                                             "--attitude-bias-deg"))
        except ValueError:
            ap.error(f"--attitude-bias-deg needs ROLL,PITCH,YAW in degrees, got "
                     f"{a.attitude_bias_deg!r}")
    # the options ride on each row's own overrides and sensing (Scene)
    scenes = [replace(s, overrides={**s.overrides, **extra}, sensing={**s.sensing, **sensing})
              for s in (design_scenes() if a.design else default_scenes())
              if not a.only or any(o in s.name for o in a.only)]
    if scenes:  # a wrong key or value is refused by name before any row flies
        try:
            load_scenario(scenario_dict(scenes[0]), scenes[0].overrides or None)
        except ValueError as exc:
            ap.error(str(exc))
    res = fly_scenes(scenes, a.jobs, progress=lambda m: print(m, file=sys.stderr, flush=True),
                     seeds=parse_seeds(a.seeds))
    for key, val in sensing.items():
        print(f"sensing.{key}: {val}")
    for key, val in extra.items():
        print(f"controller.{key}: {val}")
    print(table(res))
    return 0 if all(r.passed for r in res) else 1
