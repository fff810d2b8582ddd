"""Hover-thrust offset sweep: how far the controller's hover thrust (its initial ``T``
and thrust scale) may be from the vehicle's true one and the product still converge,
with the daemon's failsafe monitors on at the scenario's settings (Q > sigma I,
saturation timers, |delta1| bound): a run that trips ends there, as a flight would
(handed to the autopilot's safe mode), and the row says when, why, and how far the
vehicle was from the set point then.

Each offset is a full closed-loop run of :func:`sim_bridge.simulate.run` (the daemon's
tick, ``companion.daemon.lawrun``), a case of a campaign (``sim_bridge.campaign``, the
``simulate`` runner on dask.distributed; its rows in ``DIR/campaign/``).
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from sim_bridge.campaign import campaign_table
from sim_bridge.campaign_spec import CampaignSpec, scenario_base, spec_from_mapping
from sim_bridge.simulate import load_scenario


@dataclass(frozen=True)
class SweepRow:
    hover_thrust_error: float
    converged: bool  # below the settle threshold to the end, no failsafe, no fault
    final_position_error_m: float
    max_position_error_m: float
    failsafe: str | None  # the monitor's cause if one tripped (the run ended there)
    failsafe_t_s: float | None
    error_at_failsafe_m: float | None  # |xi - xi*| when it tripped


@dataclass(frozen=True)
class SweepResult:
    rows: tuple[SweepRow, ...]
    initial_error_m: float
    converging_range: tuple[float, float] | None  # contiguous range around 0
    all_failures_caught: bool  # every non-converging run ended by a failsafe
    wall_time_s: float


def sweep_spec(base: dict[str, Any], offsets: list[float], source: str = "<dict>"
               ) -> CampaignSpec:
    """The sweep as a campaign: one ``simulate`` run per offset."""
    raw = {"runner": "simulate", "batch": 1,
           "axes": {"simulation.hover_thrust_error": list(offsets)},
           "metrics": ["converged", "final_position_error_m", "max_position_error_m",
                       "failsafe", "failsafe_t_s", "error_at_failsafe_m"]}
    return spec_from_mapping(raw, base, source)


def sweep_hover_thrust(config: str | dict[str, Any], offsets: list[float],
                       workers: int | None = None, progress: bool = True,
                       out_dir: str | None = None, scheduler: str | None = None
                       ) -> SweepResult:
    """Run the sweep as a campaign in ``out_dir`` (default: a temporary directory)."""
    t0 = time.perf_counter()
    base, source = scenario_base(config)
    spec = sweep_spec(base, offsets, source)
    cols = campaign_table(spec, out_dir, scheduler, workers, progress, "sweep").to_pylist()
    bad = [c for c in cols if c["error"] is not None]
    if bad:
        raise ValueError(f"hover_thrust_error {bad[0]['simulation.hover_thrust_error']}: "
                         f"{bad[0]['error']}")
    rows = sorted((SweepRow(hover_thrust_error=c["simulation.hover_thrust_error"],
                            converged=c["converged"],
                            final_position_error_m=c["final_position_error_m"],
                            max_position_error_m=c["max_position_error_m"],
                            failsafe=c["failsafe"], failsafe_t_s=c["failsafe_t_s"],
                            error_at_failsafe_m=c["error_at_failsafe_m"]) for c in cols),
                  key=lambda r: r.hover_thrust_error)
    sc = load_scenario(base)
    xi0 = np.asarray(sc.world.initial.p_W_m)
    e0 = float(np.linalg.norm(xi0 - np.asarray(sc.controller.desired.xi_star_W_m)))
    return SweepResult(rows=tuple(rows), initial_error_m=e0,
                       converging_range=_range_around_zero(rows),
                       all_failures_caught=all(r.converged or r.failsafe is not None
                                               for r in rows),
                       wall_time_s=time.perf_counter() - t0)


def _range_around_zero(rows: list[SweepRow]) -> tuple[float, float] | None:
    es = [r.hover_thrust_error for r in rows]
    i0 = int(np.argmin(np.abs(es)))
    if not rows[i0].converged:
        return None
    lo = hi = i0
    while lo > 0 and rows[lo - 1].converged:
        lo -= 1
    while hi < len(rows) - 1 and rows[hi + 1].converged:
        hi += 1
    return float(es[lo]), float(es[hi])


def parse_offsets(spec: str) -> list[float]:
    """``"-0.3:0.3:0.05"`` (start:stop:step, inclusive) or ``"-0.1,0,0.1"``."""
    if ":" in spec:
        a, b, s = (float(x) for x in spec.split(":"))
        if not s > 0 or b < a:
            raise ValueError(f"bad offset range {spec!r}: need start <= stop and step > 0")
        return [round(x, 6) for x in np.arange(a, b + 0.5 * s, s)]
    return [float(x) for x in spec.split(",")]


def sweep_to_dir(config: str, out_dir: str, offsets: str, workers: int | None = None,
                 scheduler: str | None = None) -> SweepResult:
    """`sim-bridge sweep`: write ``sweep.json`` and ``sweep.png``."""
    os.makedirs(out_dir, exist_ok=True)
    res = sweep_hover_thrust(config, parse_offsets(offsets), workers,
                             out_dir=os.path.join(out_dir, "campaign"), scheduler=scheduler)
    with open(os.path.join(out_dir, "sweep.json"), "w", encoding="utf-8") as fh:
        json.dump(asdict(res), fh, indent=1)
    _plot(res, os.path.join(out_dir, "sweep.png"), os.path.basename(config))
    for r in res.rows:
        fs = (f"failsafe at {r.failsafe_t_s:.1f} s ({r.error_at_failsafe_m:.2f} m): "
              f"{r.failsafe}" if r.failsafe else "no failsafe")
        print(f"{r.hover_thrust_error:+.3f}: {'converged' if r.converged else 'FAILED   '} "
              f"final {r.final_position_error_m:8.3f} m, max {r.max_position_error_m:7.2f} m,"
              f" {fs}")
    print(f"converging range: {res.converging_range}; every failure caught by a failsafe: "
          f"{res.all_failures_caught}")
    return res


def _plot(res: SweepResult, path: str, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    e = [r.hover_thrust_error * 100 for r in res.rows]
    fig, ax = plt.subplots(figsize=(8, 4.5))
    ax.semilogy(e, [r.final_position_error_m for r in res.rows], "o-", label="final error")
    ax.semilogy(e, [r.max_position_error_m for r in res.rows], "s--", label="max error")
    fe = [(r.hover_thrust_error * 100, r.error_at_failsafe_m) for r in res.rows if r.failsafe]
    if fe:
        ax.semilogy(*zip(*fe, strict=True), "rx", ms=10, label="error when a failsafe trips")
    ax.axhline(0.1, color="g", ls=":", label="0.1 m")
    ax.set_xlabel("hover-thrust offset [%]")
    ax.set_ylabel("|xi - xi*| [m]")
    ax.set_title(f"{title}: hover-thrust offset sweep")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
