"""Argument section and entry point of ``companion replay`` (thin edge).

``companion replay LOG [--set KEY=VALUE]... [--config YAML] [--out DIR] [--json]``

Re-runs the observer and law from a daemon tlog's logged inputs (see
:mod:`companion.logs.replay`) and reports the largest difference from the logged outputs
and the first tick where they part. Without ``--set`` a replay that reproduces the log
exits 0 and one that does not exits 1; with ``--set`` it shows what the changed law would
have commanded from the same measurements (exit 0). ``--out DIR``: ``replay.png``
(logged vs replayed commands) and, with ``--json``, ``replay.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import asdict
from typing import Any

import numpy as np

from companion.configtools import ConfigError
from companion.logs.reader import TlogFormatError
from companion.logs.replay import ReplayError, ReplayResult, replay


def add_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    s = sub.add_parser("replay", help="re-run the law on a daemon tlog's logged inputs",
                       description=__doc__.splitlines()[0])
    s.add_argument("log", metavar="LOG", help="a tlog written by `companion run`")
    s.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="replay with a changed setting, e.g. gains.k1=0.8, "
                        "observer.bandwidth_rad_s=1.5, failsafe.delta1_max=3")
    s.add_argument("--config", metavar="YAML", help="daemon config to use instead of the "
                   "one embedded in the log")
    s.add_argument("--out", metavar="DIR", help="write replay.png (and replay.json)")
    s.add_argument("--json", action="store_true", help="with --out: also replay.json")


def summary_lines(r: ReplayResult) -> list[str]:
    ov = ", ".join(f"{k}={v}" for k, v in r.overrides) or "none"
    lines = [f"replay of {r.path}: configuration {r.config_source}, overrides {ov}",
             f"  {r.n_inputs} law steps logged, {r.n_compared} commands compared, "
             f"{r.n_sessions} engagement(s), {r.n_faults} step(s) refused"]
    for f in r.fields:
        if f.name in ("omega_sent", "throttle", "T_N", "delta1", "a_hat", "rho_hat") or \
                f.n_mismatch:
            where = f" from t={f.first_mismatch_t_s:.3f} s" if f.first_mismatch_t_s else ""
            lines.append(f"  {f.name:14s} max |replayed - logged| {f.max_abs:.3g}, "
                         f"{f.n_mismatch} tick(s) beyond float32 rounding{where}")
    if r.reproduced:
        lines.append(f"  REPRODUCED: every compared value equals the log after float32 "
                     f"rounding (largest difference {r.max_abs_diff:.3g})")
    else:
        lines.append(f"  DIFFERS from t={r.first_divergence_t_s:.3f} s (autopilot clock), "
                     f"first in {r.first_divergence_field}")
    if r.lost_input_t_s:
        lines.append(f"  {len(r.lost_input_t_s)} input record(s) lost to log damage, the "
                     f"first at t={r.lost_input_t_s[0]:.3f} s: the replay skipped those steps")
    if r.replayed_trip:
        lines.append(f"  the replayed failsafe monitors trip at {r.replayed_trip}")
    return lines


def _jsonable(r: ReplayResult) -> dict[str, Any]:
    d = asdict(r)
    d.pop("series")
    d["reproduced"] = r.reproduced
    d["max_abs_diff"] = r.max_abs_diff
    return d


def plot(r: ReplayResult, path: str) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = r.series
    t = s.t_s - s.t_s[0]
    fig, ax = plt.subplots(5, 1, figsize=(9, 10), sharex=True)
    for k, name in enumerate(("roll rate", "pitch rate", "yaw rate")):
        ax[k].plot(t, s.omega_sent_logged[:, k], label="logged", lw=1.2)
        ax[k].plot(t, s.omega_sent_replayed[:, k], "--", label="replayed", lw=1.0)
        ax[k].set_ylabel(f"{name}\n[rad/s]")
    ax[3].plot(t, s.throttle_logged, label="logged", lw=1.2)
    ax[3].plot(t, s.throttle_replayed, "--", label="replayed", lw=1.0)
    ax[3].set_ylabel("throttle")
    d = np.maximum(np.abs(s.omega_sent_replayed - s.omega_sent_logged).max(axis=1), 1e-12)
    ax[4].semilogy(t, d, lw=1.0)
    ax[4].set_ylabel("max |Δω|\n[rad/s]")
    ax[4].set_xlabel("time since the first compared tick [s]")
    ax[0].legend(loc="upper right")
    title = "reproduced" if r.reproduced else (
        f"differs from t={r.first_divergence_t_s:.2f} s ({r.first_divergence_field})")
    ov = ", ".join(f"{k}={v}" for k, v in r.overrides)
    fig.suptitle(f"companion replay: {title}" + (f"\n--set {ov}" if ov else ""))
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def run(args: argparse.Namespace, overrides: dict[str, Any]) -> int:
    try:
        r = replay(args.log, overrides, args.config)
    except (ReplayError, ConfigError, TlogFormatError, OSError) as exc:
        print(f"companion: error: {exc}", file=sys.stderr)
        return 2
    print("\n".join(summary_lines(r)))
    if args.out:
        os.makedirs(args.out, exist_ok=True)
        print(f"  plot: {plot(r, os.path.join(args.out, 'replay.png'))}")
        if args.json:
            p = os.path.join(args.out, "replay.json")
            with open(p, "w") as f:
                json.dump(_jsonable(r), f, indent=2)
            print(f"  metrics: {p}")
    return 0 if (r.reproduced or overrides) else 1
