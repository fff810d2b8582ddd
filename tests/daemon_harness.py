"""Loopback flights for the daemon tests: `sim-bridge serve` and `companion run` as two
OS processes talking real MAVLink over UDP/TCP and real MJPEG over HTTP.

Flights are in lockstep by default (``--lockstep`` on both: the emulator waits for the
daemon's answer at each sync point, :mod:`sim_bridge.serve_lockstep`), so they are the same
on an idle and on a loaded machine and run at the product's defaults
(``link.attitude_stale_s`` 0.2 s). ``lockstep=False`` flies real time (``speed`` x), with
the loaded-machine tolerance STALE_SET."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from sim_bridge.serve_process import child_env, link_urls, start_serve, stop_process

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
XI_STAR = np.array([-3.0, 0.0, -3.0])
STALE_SET = "link.attitude_stale_s=0.8"


@dataclass
class Flight:
    out: Path
    rc: int
    stdout: str
    serve_stdout: str
    status: dict[str, Any]
    truth: dict[str, np.ndarray] = field(default_factory=dict)
    modes: list[str] = field(default_factory=list)

    def pos(self) -> np.ndarray:
        return np.stack([self.truth["x_m"], self.truth["y_m"], self.truth["z_m"]], axis=1)

    def err_m(self) -> np.ndarray:
        return np.linalg.norm(self.pos() - XI_STAR, axis=1)

    def transitions(self) -> list[tuple[float, str, str]]:
        """(t_s, src, dst) from the daemon's stdout."""
        out = []
        for line in self.stdout.splitlines():
            if "->" in line and line.startswith("companion: t="):
                head = line.split(":", 2)
                t = float(head[1].strip().split()[0][2:])
                src, dst = head[1].strip().split()[1], head[1].strip().split()[3]
                out.append((t, src, dst))
        return out


def serve_config(tmp: Path, flavour: str, faults: list[dict[str, Any]] | None = None,
                 target: str = "dots", extra: dict[str, Any] | None = None) -> Path:
    src = ROOT / "configs" / "emulator" / f"{flavour}_sitl.yaml"
    cfg = yaml.safe_load(src.read_text())
    cfg["camera"]["calibration"] = str(ROOT / "configs" / "cameras" / "sim_640x480.yaml")
    cfg["camera"]["target"] = target
    if target == "aruco":
        cfg["camera"]["aruco_corners"] = [1, 0, 3, 2]
    cfg["faults"] = faults or []
    for k, v in (extra or {}).items():
        cfg.setdefault(k, {}).update(v)
    p = tmp / f"serve_{flavour}.yaml"
    p.write_text(yaml.safe_dump(cfg))
    return p


def fly(tmp: Path, flavour: str = "px4", speed: float | None = None, servo_s: float = 30.0,
        faults: list[dict[str, Any]] | None = None, target: str = "dots",
        daemon_set: tuple[str, ...] = (), daemon_timeout_s: float = 240.0,
        linger_s: float = 3.0, p0_W_m: tuple[float, float, float] | None = None,
        serve_extra: dict[str, Any] | None = None, lockstep: bool = True,
        stale_set: bool | None = None,
        on_daemon: Callable[[subprocess.Popen[str]], Callable[[], None]] | None = None,
        daemon_argv0: tuple[str, ...] | None = None) -> Flight:
    """One flight; ``linger_s``: simulated seconds flown after the daemon's first FAILSAFE
    / PASSIVE (then it is stopped). ``speed``: real-time flights 4x by default; lockstep
    flights unpaced (None) or capped at ``speed``. ``stale_set``: STALE_SET on (True) or
    off (False, the product's ``link.attitude_stale_s``); None: off in lockstep, on in
    real time. ``on_daemon(proc)``: called once the daemon started, returns what to call
    before it is stopped (the fault matrix's CPU starvation). ``daemon_argv0``: what runs
    `companion` (default its console script; the slim install's test: a wrapper)."""
    tmp.mkdir(parents=True, exist_ok=True)
    (tmp / "companion.session").unlink(missing_ok=True)  # a fresh emulator: a fresh start
    extra: dict[str, Any] = {"initial": {"p_W_m": list(p0_W_m)}} if p0_W_m is not None \
        else {}
    extra["status"] = {"period_s": 0.2}  # the linger below follows simulated time
    for k, v in (serve_extra or {}).items():
        extra.setdefault(k, {}).update(v)
    cfg = serve_config(tmp, flavour, faults, target, extra)
    s_url, d_url = link_urls(flavour)
    env = child_env()
    speed = speed if speed is not None else (0.0 if lockstep else 4.0)
    ls = ["--lockstep"] if lockstep else []
    serve = start_serve([str(cfg), "--autopilot", flavour, "--url", s_url, "--speed",
                         str(speed), "--mjpeg-port", "0", "--truth-log",
                         str(tmp / "truth.csv"), "--status", str(tmp / "status.json"), *ls],
                        cwd=tmp, ready_timeout_s=30.0)
    try:
        cmd = daemon_command(flavour, d_url, serve.camera_url, tmp / "companion.tlog",
                             servo_s, target, daemon_set, lockstep=lockstep,
                             stale_set=stale_set)
        if daemon_argv0 is not None:
            cmd = [*daemon_argv0, *cmd[1:]]
        with open(tmp / "daemon.txt", "w") as log:
            d = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, text=True, env=env,
                                 cwd=tmp)
            release = on_daemon(d) if on_daemon is not None else None
            t_end = time.monotonic() + daemon_timeout_s
            handover: float | None = None
            while d.poll() is None and time.monotonic() < t_end:
                time.sleep(0.2)
                if handover is None:
                    handover = _handover_t(tmp / "daemon.txt")
                if handover is not None and _sim_t(tmp / "status.json") > handover + linger_s:
                    break
            if release is not None:
                release()
            stop_process(d, 5.0)
        time.sleep(0.3)
    finally:
        serve.stop()
    status = json.loads((tmp / "status.json").read_text())
    f = Flight(tmp, d.returncode, (tmp / "daemon.txt").read_text(), serve.output(), status)
    f.truth, f.modes = read_truth(tmp / "truth.csv")
    return f


def _handover_t(log: Path) -> float | None:
    """The autopilot time of the daemon's first FAILSAFE / PASSIVE transition, if any."""
    for line in log.read_text().splitlines():
        if line.startswith("companion: t=") and any(f"-> {x}:" in line
                                                      for x in ("FAILSAFE", "PASSIVE")):
            return float(line.split()[1][2:])
    return None


def _sim_t(status: Path) -> float:
    """The emulator's simulated time from its status file (-inf before the first)."""
    try:
        return float(json.loads(status.read_text())["t_s"])
    except (OSError, ValueError, KeyError):
        return float("-inf")


def daemon_command(flavour: str, d_url: str, camera_url: str, tlog: Path, servo_s: float,
                   target: str = "dots", daemon_set: tuple[str, ...] = (),
                   out: Path | None = None, lockstep: bool = False,
                   stale_set: bool | None = None) -> list[str]:
    """`companion run ... --engage` as the loopback flights start it (``out``: the
    session marker's directory, default the tlog's). ``lockstep``: against ``sim-bridge
    serve --lockstep``. ``stale_set``: STALE_SET on / off; None: off in lockstep (the
    product's defaults), on in real time."""
    dcfg = ROOT / "configs" / "daemon" / f"emulator_{flavour}.yaml"
    cmd = [str(BIN / "companion"), "run", str(dcfg), "--mavlink", d_url, "--camera",
           camera_url, "--engage", "--tlog", str(tlog), "--duration", str(servo_s),
           "--out", str(out or Path(tlog).parent)]
    if target == "aruco":
        cmd += ["--set", "vision.detector=aruco"]
    if lockstep:
        cmd.append("--lockstep")
    # Real time on the shared 2-core test machine, loaded by parallel suites, stalls the
    # emulator (stalls of ~0.3 s seen at load 5; its pacer then slips, catching up at most
    # 0.05 s of simulated time) and the daemon: tolerate 0.8 s without ATTITUDE instead of
    # the product default 0.2 s, so that only the injected faults trip. Lockstep flights
    # keep the product's default (and so do the fault matrix's real-time rows).
    stale = (not lockstep) if stale_set is None else stale_set
    for s in ((STALE_SET, *daemon_set) if stale else (*daemon_set,)):
        cmd += ["--set", s]
    return cmd


def read_truth(path: Path) -> tuple[dict[str, np.ndarray], list[str]]:
    """The emulator's ground-truth CSV: numeric columns, and the mode per row."""
    with open(path, encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    truth = {k: np.array([float(r[k]) for r in rows]) for k in (rows[0] if rows else {})
             if k not in ("mode", "demand")}
    return truth, [r["mode"] for r in rows]


def tlog_messages(path: Path, types: set[str]) -> list[Any]:
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    m = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    out = []
    while True:
        x = m.recv_match(type=list(types))
        if x is None:
            break
        out.append(x)
    return out
