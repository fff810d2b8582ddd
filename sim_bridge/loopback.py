"""SITL-style loopback: `sim-bridge serve` and `companion run` as two OS processes on
this machine, talking real MAVLink over UDP (PX4) or TCP (ArduPilot) and real MJPEG over
HTTP. Edge module: it only starts, watches and stops processes and reads the emulator's
ground truth; nothing of the companion is imported.

``sim-bridge loopback [CONFIG] [--autopilot px4|ardupilot] [--speed N] [--duration S]
[--lockstep] --out DIR`` flies the built-in scenario (or the emulator scenario CONFIG) with the
product's daemon config and writes ``metrics.json``
(final and per-time position errors from the emulator's ground truth), the daemon's
``companion.tlog`` and stdout, the truth CSV, and ``position.png``.
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import yaml

from sim_bridge.cpu_quota import CpuQuota
from sim_bridge.serve_process import (
    child_env,
    link_urls,
    process_cpu_s,
    start_serve,
    stop_process,
)
from sim_bridge.sim_metrics import settle_time

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class LoopbackResult:
    """The keys of `sim-bridge simulate`'s metrics (over the servoing window, ground truth
    from the emulator, the law's internals from the daemon's tlog) plus the loopback's."""

    final_position_error_m: float
    max_position_error_m: float
    settle_time_s: float | None  # after engaging: error stays below 0.1 m from then on
    converged: bool  # settled, the daemon exited 0 and no failsafe
    final_image_error: float | None  # |delta1| of the last law tick
    observer_error_final: float | None  # sqrt(|W - W^|^2 + |F - F^|^2), true a
    max_body_rate_rad_s: float
    min_thrust_N: float
    max_thrust_N: float
    error_at_s: dict[str, float]  # |xi - xi*| at times after engaging
    autopilot: str
    servo_s: float  # requested servoing time (autopilot clock)
    daemon_exit_code: int
    transitions: tuple[str, ...]  # the daemon's state-machine lines
    out_dir: str


def _bin(name: str) -> str:
    return str(Path(sys.executable).parent / name)


def run_loopback(out_dir: str, autopilot: str = "px4", speed: float = 1.0,
                 duration_s: float = 60.0, daemon_config: str | None = None,
                 progress: bool = True, serve_config: str | None = None,
                 lockstep: bool = False, daemon_cpu_quota: float | None = None
                 ) -> LoopbackResult:
    """Fly the loopback (see the module docstring); returns the measured result.
    ``lockstep``: both processes share simulated time (:mod:`sim_bridge.serve_lockstep`).
    ``daemon_cpu_quota``: the daemon's process held to this many cores (a cgroup,
    :mod:`sim_bridge.cpu_quota`); its CPU time and throttling go to ``quota.json``."""
    quota = CpuQuota.create(daemon_cpu_quota) if daemon_cpu_quota is not None else None
    out = Path(out_dir).resolve()  # the processes run in it: no relative paths
    out.mkdir(parents=True, exist_ok=True)
    # a fresh emulator: a marker from an earlier, killed loopback daemon means nothing
    (out / "companion.session").unlink(missing_ok=True)
    dcfg = Path(daemon_config) if daemon_config else (
        ROOT / "configs" / "daemon" / f"emulator_{autopilot}.yaml")
    controller = yaml.safe_load(dcfg.read_text())["controller"]
    desired = controller["desired"]
    s_url, d_url = link_urls(autopilot)
    scenario = [] if serve_config is None else [str(Path(serve_config).resolve())]
    serve = start_serve([*scenario, "--autopilot", autopilot, "--url", s_url, "--speed",
                         str(speed), "--mjpeg-port", "0", "--truth-log",
                         str(out / "truth.csv"), *(["--lockstep"] if lockstep else [])],
                        cwd=out)
    rc = -1
    try:
        camera = serve.camera_url
        cmd = [_bin("companion"), "run", str(dcfg), "--mavlink", d_url, "--camera", camera,
               "--engage", "--tlog", str(out / "companion.tlog"), "--out", str(out),
               "--duration", str(duration_s), *(["--lockstep"] if lockstep else [])]
        if progress:
            print(f"loopback: sim-bridge serve ({autopilot}, "
                  f"{'lockstep, ' if lockstep else ''}{speed:g}x) + "
                  f"{' '.join(cmd[1:3])} ... --engage --duration {duration_s:g}",
                  file=sys.stderr)
        with open(out / "companion.txt", "w", encoding="utf-8") as log:
            d = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, text=True,
                                 env=child_env(), cwd=out)
            t_start = time.monotonic()
            if quota is not None:
                quota.add(d.pid)
            cpu_s = 0.0
            # a net against a hang, never a bound on the flight: lockstep's pace is the
            # machine's (a 30 s flight took 230 s of wall time at load 13), and a silent
            # peer ends lockstep after 30 s anyway
            limit = time.monotonic() + (120.0 + 20.0 * duration_s if lockstep else
                                        60.0 + 2.0 * duration_s / max(speed, 0.1))
            while d.poll() is None and time.monotonic() < limit:
                time.sleep(0.5)
                cpu_s = process_cpu_s(d.pid, cpu_s)
            wall_s = time.monotonic() - t_start
            rc = stop_process(d, 10.0)
        if quota is not None:
            st = quota.stats()
            (out / "quota.json").write_text(json.dumps(
                {"cpu_quota_cores": quota.fraction, "cgroup": str(quota.path),
                 "daemon_cpu_s": cpu_s, "daemon_wall_s": wall_s,
                 "daemon_cpu_share": cpu_s / wall_s if wall_s > 0 else None,
                 "periods": st.periods, "throttled_periods": st.throttled_periods,
                 "throttled_s": st.throttled_s}, indent=1))
    finally:
        serve.stop()
        if quota is not None:
            quota.close()
    return _result(out, autopilot, duration_s, rc, desired,
                   float(controller["vehicle_mass_kg"]))


def _result(out: Path, autopilot: str, duration_s: float, rc: int,
            desired: dict[str, object], mass_kg: float) -> LoopbackResult:
    with open(out / "truth.csv", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        raise RuntimeError(f"no ground truth in {out / 'truth.csv'}")
    cols = {k: np.array([float(r[k]) for r in rows]) for k in rows[0]
            if k not in ("mode", "demand")}
    t = cols["t_s"]
    p = np.stack([cols["x_m"], cols["y_m"], cols["z_m"]], axis=1)
    xi_star = np.asarray(desired["xi_star_W_m"], dtype=float)
    modes = [r["mode"].upper() for r in rows]
    commanded = [i for i, m in enumerate(modes) if m in ("OFFBOARD", "GUIDED_NOGPS", "GUIDED")]
    i0 = commanded[0] if commanded else 0
    i1 = commanded[-1] if commanded else len(t) - 1
    t0 = t[i0]
    w = slice(i0, i1 + 1)
    err = np.linalg.norm(p - xi_star, axis=1)
    at = {f"{s:g}": float(err[min(int(np.searchsorted(t, t0 + s)), len(t) - 1)])
          for s in (10.0, 20.0, 40.0, 60.0, 120.0) if t0 + s <= t[i1]}
    text = (out / "companion.txt").read_text(encoding="utf-8")
    trans = tuple(x for x in text.splitlines() if "->" in x and x.startswith("companion: t="))
    settle = settle_time(t[w] - t0, err[w], 0.1)
    rates = np.stack([cols["p_rad_s"], cols["q_rad_s"], cols["r_rad_s"]], axis=1)[w]
    img, obs = _law_internals(out / "companion.tlog", cols, desired, mass_kg)
    res = LoopbackResult(
        final_position_error_m=float(err[i1]), max_position_error_m=float(err[w].max()),
        settle_time_s=settle,
        converged=bool(settle is not None and rc == 0
                       and not any("FAILSAFE" in x for x in trans)),
        final_image_error=img, observer_error_final=obs,
        max_body_rate_rad_s=float(np.linalg.norm(rates, axis=1).max()),
        min_thrust_N=float(cols["thrust_N"][w].min()),
        max_thrust_N=float(cols["thrust_N"][w].max()), error_at_s=at, autopilot=autopilot,
        servo_s=duration_s, daemon_exit_code=rc, transitions=trans, out_dir=str(out))
    # without out_dir: two flights of one config give byte-identical files (lockstep)
    (out / "metrics.json").write_text(json.dumps(
        {k: v for k, v in asdict(res).items() if k != "out_dir"}, indent=1))
    _plot(t, p, xi_star, t0, out / "position.png")
    return res


def _law_internals(tlog: Path, truth: dict[str, np.ndarray], desired: dict[str, object],
                   mass_kg: float) -> tuple[float | None, float | None]:
    """Last |delta1| and the observer error at the last law tick: the daemon logs its
    filter states (DEBUG_FLOAT_ARRAY "ibvs", docs/daemon_log_format.md); the truth gives
    W = V_B / l and F = a m R^T dv/dt with the true a = 1 / (m l)."""
    from companion.frames import quat_wxyz_to_R
    from companion.ibvs.features import image_length_scale
    from companion.logs.reader import read_tlog

    if not tlog.exists():
        return None, None
    cols = read_tlog(tlog, types=["DEBUG_FLOAT_ARRAY"]).columns.get("DEBUG_FLOAT_ARRAY")
    if cols is None or len(cols.t_s) == 0:
        return None, None
    sel = cols.fields["array_id"] == 1
    if not np.any(sel):
        return None, None
    data = cols.fields["data"][sel]
    last = data[-1].astype(float)
    t_law = float(cols.fields["time_usec"][sel][-1]) * 1e-6
    img = float(np.linalg.norm(last[6:9]))
    l = image_length_scale(np.asarray(desired["marks_W_m"], dtype=float))
    a = 1.0 / (mass_kg * l)
    t = truth["t_s"]
    k = int(np.clip(np.searchsorted(t, t_law), 1, len(t) - 2))
    R = quat_wxyz_to_R(np.array([truth[c][k] for c in ("qw", "qx", "qy", "qz")]))
    v = np.array([truth[c][k] for c in ("vx_m_s", "vy_m_s", "vz_m_s")])
    dv = np.array([(truth[c][k + 1] - truth[c][k - 1]) / (t[k + 1] - t[k - 1])
                   for c in ("vx_m_s", "vy_m_s", "vz_m_s")])
    W = R.T @ v / l
    F = a * mass_kg * (R.T @ dv)  # f: total force incl. gravity (eq. 2), body frame
    W1, W2, F1, F2 = last[27:30], last[30:33], last[33:36], last[36:39]
    obs = float(np.sqrt(np.sum((W - (W1 + a * W2)) ** 2) + np.sum((F - (F1 + a * F2)) ** 2)))
    return img, obs


def _plot(t: np.ndarray, p: np.ndarray, xi_star: np.ndarray, t0: float, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5))
    for i, n in enumerate("xyz"):
        ax.plot(t, p[:, i], label=f"{n} [m] (truth)")
        ax.axhline(xi_star[i], ls=":", color=f"C{i}", lw=0.8)
    ax.axvline(t0, color="k", lw=0.8, ls="--", label="engaged")
    ax.set_xlabel("simulated time [s]")
    ax.set_ylabel("NED position [m]")
    ax.legend(loc="right")
    ax.set_title("loopback flight: sim-bridge serve + companion run")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def loopback_main(out_dir: str, autopilot: str, speed: float, duration_s: float,
                  daemon_config: str | None, serve_config: str | None = None,
                  lockstep: bool = False, daemon_cpu_quota: float | None = None) -> int:
    """`sim-bridge loopback`: fly, print the summary; exit 0 when it converged."""
    r = run_loopback(out_dir, autopilot, speed, duration_s, daemon_config,
                     serve_config=serve_config, lockstep=lockstep,
                     daemon_cpu_quota=daemon_cpu_quota)
    for line in r.transitions:
        print(line)
    print(f"loopback ({r.autopilot}): final |xi - xi*| = {r.final_position_error_m:.3f} m; "
          f"at " + ", ".join(f"{k} s: {v:.3f} m" for k, v in r.error_at_s.items())
          + f"; settled (< 0.1 m) {r.settle_time_s} s after engaging; final image error "
          f"{r.final_image_error}; observer error {r.observer_error_final}; daemon exit "
          f"{r.daemon_exit_code}; {r.out_dir}/metrics.json")
    if daemon_cpu_quota is not None:
        q = json.loads((Path(r.out_dir) / "quota.json").read_text())
        print(f"loopback: daemon held to {q['cpu_quota_cores']:g} core: it used "
              f"{100 * (q['daemon_cpu_share'] or 0):.1f} % of one core, throttled in "
              f"{q['throttled_periods']} of {q['periods']} periods ({q['throttled_s']:.1f} s)")
    return 0 if r.converged else 1
