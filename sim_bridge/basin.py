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
  vectorised across initial conditions and split over a process pool. ``converged`` is
  the product's answer (converged and no monitor tripped); ``converged_monitors_off``
  what the law alone does (the batch runs go on after a trip, so both come from one run).
"""

from __future__ import annotations

import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.configtools import build, load_yaml
from companion.daemon import lawrun
from companion.daemon.failsafe import MONITORS, FailsafeBatch
from companion.frames import R_WB_to_euler
from companion.ibvs.features import (
    bearings_from_points,
    compute_features,
    features_valid,
    image_length_scale,
)
from sim_bridge import plant
from sim_bridge.simulate import Scenario, load_scenario, sim_hover_throttle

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
    rate_hz: float = 20.0  # the law's rate in the batch runs (ideal sensing)
    converged_error_m: float = 0.3  # final |xi - xi*| below this counts as converged
    chunk: int = 320  # initial conditions per vectorised batch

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


def _chunk_run(args: tuple[Any, ...]) -> BatchOutcome:
    sc, xi0, duration_s, rate_hz = args
    return run_batch(sc, xi0, duration_s, rate_hz)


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


def basin_map(sc: Scenario, cfg: BasinConfig, workers: int | None = None,
              progress: bool = True) -> BasinResult:
    """Compute the regions and the simulated basin over the grid (see module doc)."""
    t0 = time.perf_counter()
    c, w = sc.controller, sc.world
    xs = np.asarray(c.desired.xi_star_W_m, dtype=float)
    z = xs[2] if cfg.z_m is None else cfg.z_m
    x = np.linspace(*cfg.x_range_m, cfg.grid)
    y = np.linspace(*cfg.y_range_m, cfg.grid)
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

    chunks = [xi0[i:i + cfg.chunk] for i in range(0, len(xi0), cfg.chunk)]
    workers = workers or os.cpu_count() or 1
    outs: list[BatchOutcome] = []
    with ProcessPoolExecutor(max_workers=workers) as ex:
        jobs = [(sc, ch, cfg.duration_s, cfg.rate_hz) for ch in chunks]
        for i, o in enumerate(ex.map(_chunk_run, jobs)):
            outs.append(o)
            if progress:
                print(f"\rbasin: {min((i + 1) * cfg.chunk, len(xi0))}/{len(xi0)} initial "
                      f"conditions, {time.perf_counter() - t0:.1f} s", end="", file=sys.stderr)
    if progress:
        print(file=sys.stderr)
    err = np.concatenate([o.final_error_m for o in outs])
    code = np.concatenate([o.trip_code for o in outs])
    conv_law = err < cfg.converged_error_m
    shape = X.shape
    res = BasinResult(
        x_m=x, y_m=y, z_m=float(z), lambda_min_Q=lam.reshape(shape),
        delta1_norm=np.sqrt(dd).reshape(shape), L0_estimate=L0.reshape(shape),
        converged=(conv_law & (code == 0)).reshape(shape), final_error_m=err.reshape(shape),
        converged_monitors_off=conv_law.reshape(shape), failsafe_code=code.reshape(shape),
        failsafe_t_s=np.concatenate([o.trip_t_s for o in outs]).reshape(shape),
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
                 workers: int | None = None) -> BasinResult:
    """`sim-bridge basin`: write ``basin.json`` and ``basin.png``."""
    sc = load_scenario(config)
    cfg = load_basin_config(config, grid, duration_s)
    res = basin_map(sc, cfg, workers)
    os.makedirs(out_dir, exist_ok=True)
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
