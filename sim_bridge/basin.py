"""Basin of attraction: the paper's Fig. 2 as a tool (section 4, eqs. 45, 46, 51).

Over a grid of initial positions in a horizontal plane (the ``(y, x)`` cross-section at
the set point's height, vehicle hovering level at rest), it computes:

- ``D_sigma``: where ``Q > sigma I`` (smallest eigenvalue of Q above sigma);
- ``D_delta``: where ``|delta1| < m_delta`` (eq. 45);
- the estimated basin of eq. (46) with the paper's approximation (51) of ``L(0)``:
  ``L(0) ~ a/2 d^T (Q + (k1b + k2b d^T Q d) I) d + (a + k1^2)/(2a) |d|^2`` with
  ``k1b = k1 k2 / a``, ``k2b = kappa_rho k1^2 / a^2``, inside ``L(0) < m_delta^2 / 2``;
- which initial conditions actually converge: the closed loop (ideal plant, exact
  features, the daemon's own tick ``companion.daemon.lawrun`` with the scenario's gains,
  attitude tracking and failsafe monitors) simulated from every grid point at once,
  vectorised across initial conditions, as a campaign (``sim_bridge.campaign``: the
  ``ideal_batch`` runner on dask.distributed, its rows in ``DIR/campaign/``). ``converged`` is
  the product's answer (converged and no monitor tripped); ``converged_monitors_off``
  what the law alone does (the batch runs go on after a trip, so both come from one run).
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.configtools import build, load_yaml
from companion.daemon.failsafe import MONITORS
from companion.ibvs.features import (
    bearings_from_points,
    compute_features,
    features_valid,
    image_length_scale,
)
from sim_bridge.campaign import campaign_table
from sim_bridge.campaign_runners import BATCH_DEFAULT, IdealParams
from sim_bridge.campaign_spec import CampaignSpec, scenario_base, spec_from_mapping
from sim_bridge.simulate import load_scenario

Array = NDArray[np.float64]


@dataclass(frozen=True)
class BasinConfig:
    """The ``basin:`` section of a scenario (all optional)."""

    m_delta: float = 2.5  # eq. (45)
    x_range_m: tuple[float, float] = (-7.0, -1.0)
    y_range_m: tuple[float, float] = (-5.0, 5.0)
    z_m: float | None = None  # plane height (NED); None: the set point's
    grid: int = 50  # points per axis
    duration_s: float = 80.0
    rate_hz: float = IdealParams.rate_hz  # the law's rate in the batch (ideal sensing)
    converged_error_m: float = IdealParams.converged_error_m  # final |xi - xi*| below
    chunk: int = BATCH_DEFAULT["ideal_batch"]  # initial conditions per batch (a task)

    def __post_init__(self) -> None:
        if not self.grid >= 2:
            raise ValueError("grid must be >= 2")
        if not (self.m_delta > 0 and self.duration_s > 0 and self.rate_hz > 0):
            raise ValueError("m_delta, duration_s and rate_hz must be > 0")


@dataclass(frozen=True)
class BasinResult:
    x_m: Array  # (nx,) grid along north
    y_m: Array  # (ny,) grid along east
    z_m: float
    lambda_min_Q: Array  # (nx, ny)
    delta1_norm: Array
    L0_estimate: Array  # eq. (51)
    converged: Array  # bool (nx, ny): the product's answer (converged, no failsafe)
    final_error_m: Array  # at the end (the law's runs go on after a trip)
    converged_monitors_off: Array  # the law converged, whether or not a monitor tripped
    failsafe_code: Array  # int: 0 none, else 1 + index in failsafe.MONITORS (first trip)
    failsafe_t_s: Array  # when (NaN: none)
    sigma: float
    m_delta: float
    xi_star_W_m: Array
    wall_time_s: float
    n_initial_conditions: int
    extent_y_m: float = field(default=float("nan"))  # converged extent through xi* along y
    extent_x_m: float = field(default=float("nan"))
    d_sigma_extent_y_m: float = field(default=float("nan"))  # D_sigma through xi*
    d_sigma_extent_x_m: float = field(default=float("nan"))
    d_delta_inside_d_sigma: bool = False  # the paper's requirement on m_delta


def basin_spec(base: dict[str, Any], cfg: BasinConfig, source: str = "<dict>"
               ) -> CampaignSpec:
    """The basin as a campaign: the grid's north and east as axes of the start, at the
    plane's height, flown by the ``ideal_batch`` runner."""
    xs = np.asarray(load_scenario(base).controller.desired.xi_star_W_m, dtype=float)
    z = float(xs[2] if cfg.z_m is None else cfg.z_m)
    raw = {"runner": "ideal_batch", "batch": cfg.chunk,
           "set": {"simulation.duration_s": cfg.duration_s, "initial.p_W_m[2]": z},
           "axes": {"initial.p_W_m[0]": np.linspace(*cfg.x_range_m, cfg.grid).tolist(),
                    "initial.p_W_m[1]": np.linspace(*cfg.y_range_m, cfg.grid).tolist()},
           "metrics": ["converged", "converged_monitors_off", "final_position_error_m",
                       "failsafe_monitor", "failsafe_t_s"],
           "ideal": {"rate_hz": cfg.rate_hz, "converged_error_m": cfg.converged_error_m}}
    return spec_from_mapping(raw, base, source)


def basin_map(config: str | dict[str, Any], cfg: BasinConfig, workers: int | None = None,
              progress: bool = True, out_dir: str | None = None,
              scheduler: str | None = None) -> BasinResult:
    """Compute the regions and the simulated basin over the grid (see module doc). The
    simulated part is a campaign (``sim_bridge.campaign``) in ``out_dir`` (resumed if it
    is there; default: a temporary directory)."""
    t0 = time.perf_counter()
    base, source = scenario_base(config)
    sc = load_scenario(base)
    c, w = sc.controller, sc.world
    spec = basin_spec(base, cfg, source)
    x = np.asarray(spec.axes[0].values)
    y = np.asarray(spec.axes[1].values)
    z = dict(spec.fixed)["initial.p_W_m[2]"]
    xs = np.asarray(c.desired.xi_star_W_m, dtype=float)
    X, Y = np.meshgrid(x, y, indexing="ij")
    xi0 = np.stack([X.ravel(), Y.ravel(), np.full(X.size, z)], axis=1)
    R0 = np.broadcast_to(w.initial.R_WB, (xi0.shape[0], 3, 3))
    marks, eta = w.target.marks_W_m, w.target.normal_W
    f = compute_features(bearings_from_points(marks, xi0, R0), np.swapaxes(R0, -1, -2) @ eta,
                         check=False)
    lam = np.where(features_valid(f), f.lambda_min_Q, -np.inf)
    d1 = f.q - np.swapaxes(R0, -1, -2) @ c.b_star_W()
    a = 1.0 / (w.vehicle.mass_kg * image_length_scale(marks))
    g = c.control_gains
    k1b, k2b = g.k1 * g.k2 / a, g.kappa_rho * g.k1**2 / a**2
    dQd = np.einsum("bi,bij,bj->b", d1, f.Q, d1)
    dd = np.einsum("bi,bi->b", d1, d1)
    L0 = 0.5 * a * (dQd + (k1b + k2b * dQd) * dd) + (a + g.k1**2) / (2 * a) * dd  # (51)

    cols = campaign_table(spec, out_dir, scheduler, workers, progress, "basin").to_pydict()
    err = np.array([np.inf if e is None else e for e in cols["final_position_error_m"]])
    code = np.array([0 if m is None else 1 + MONITORS.index(m)
                     for m in cols["failsafe_monitor"]])
    shape = X.shape
    res = BasinResult(
        x_m=x, y_m=y, z_m=float(z), lambda_min_Q=lam.reshape(shape),
        delta1_norm=np.sqrt(dd).reshape(shape), L0_estimate=L0.reshape(shape),
        converged=np.array(cols["converged"], dtype=bool).reshape(shape),
        final_error_m=err.reshape(shape),
        converged_monitors_off=np.array(cols["converged_monitors_off"],
                                        dtype=bool).reshape(shape),
        failsafe_code=code.reshape(shape),
        failsafe_t_s=np.array([np.nan if t is None else t for t in cols["failsafe_t_s"]]
                              ).reshape(shape),
        sigma=c.sigma,
        m_delta=cfg.m_delta, xi_star_W_m=xs, wall_time_s=time.perf_counter() - t0,
        n_initial_conditions=int(xi0.shape[0]),
    )
    ex_x, ex_y = _extents(res, res.converged)
    ds_x, ds_y = _extents(res, res.lambda_min_Q > res.sigma)
    inside = bool(np.all((res.lambda_min_Q > res.sigma)[res.delta1_norm < res.m_delta]))
    return replace(res, extent_x_m=ex_x, extent_y_m=ex_y, d_sigma_extent_x_m=ds_x,
                   d_sigma_extent_y_m=ds_y, d_delta_inside_d_sigma=inside)


def _extents(r: BasinResult, region: Array) -> tuple[float, float]:
    """Length of a region (boolean grid) along the grid lines through xi*."""
    i = int(np.argmin(np.abs(r.x_m - r.xi_star_W_m[0])))
    j = int(np.argmin(np.abs(r.y_m - r.xi_star_W_m[1])))

    def run_len(mask: Array, centre: int, coords: Array) -> float:
        lo = hi = centre
        if not mask[centre]:
            return 0.0
        while lo > 0 and mask[lo - 1]:
            lo -= 1
        while hi < len(mask) - 1 and mask[hi + 1]:
            hi += 1
        return float(coords[hi] - coords[lo])

    return run_len(region[:, j], i, r.x_m), run_len(region[i, :], j, r.y_m)


def load_basin_config(path: str, grid: int | None = None,
                      duration_s: float | None = None) -> BasinConfig:
    raw = dict(load_yaml(path).get("basin") or {})
    if grid is not None:
        raw["grid"] = grid
    if duration_s is not None:
        raw["duration_s"] = duration_s
    return build(BasinConfig, raw, path, "basin")


def basin_to_dir(config: str, out_dir: str, grid: int | None = None,
                 duration_s: float | None = None,
                 workers: int | None = None, scheduler: str | None = None) -> BasinResult:
    """`sim-bridge basin`: write ``basin.json``, ``basin.png`` and the campaign's rows
    (``campaign/cases.parquet``)."""
    cfg = load_basin_config(config, grid, duration_s)
    os.makedirs(out_dir, exist_ok=True)
    res = basin_map(config, cfg, workers, out_dir=os.path.join(out_dir, "campaign"),
                    scheduler=scheduler)
    d = asdict(res)
    js = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in d.items()}
    js["final_error_m"] = [[None if not np.isfinite(e) else e for e in row]
                           for row in res.final_error_m.tolist()]
    for k in ("lambda_min_Q", "failsafe_t_s"):
        js[k] = [[None if not np.isfinite(e) else e for e in row]
                 for row in getattr(res, k).tolist()]
    with open(os.path.join(out_dir, "basin.json"), "w", encoding="utf-8") as fh:
        json.dump(js, fh)
    from sim_bridge.plots_basin import plot_basin

    plot_basin(res, os.path.join(out_dir, "basin.png"), title=os.path.basename(config))
    print(f"basin: {res.n_initial_conditions} initial conditions in {res.wall_time_s:.1f} s; "
          f"{int(res.converged.sum())} converge; through xi*: simulated basin "
          f"{res.extent_y_m:.2f} m along y, {res.extent_x_m:.2f} m along x; D_sigma "
          f"{res.d_sigma_extent_y_m:.2f} m along y, {res.d_sigma_extent_x_m:.2f} m along x; "
          f"D_delta inside D_sigma: {res.d_delta_inside_d_sigma}")
    trips = ", ".join(f"{m} {int(np.sum(res.failsafe_code == i + 1))}"
                      for i, m in enumerate(MONITORS))
    print(f"basin: failsafe monitors (the product's, at its defaults) tripped: {trips}; "
          f"{int(res.converged_monitors_off.sum())} converge with the monitors off")
    return res
