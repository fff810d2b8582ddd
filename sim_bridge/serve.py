"""``sim-bridge serve``: the MAVLink plant emulator process (edge: sockets, files, signals).

One loop, in simulated time: read what the client sent (through the up-link faults),
let the :class:`~sim_bridge.emulator.Emulator` handle it, step the physics, send what
the autopilot personality emits (through the down-link faults), hand camera captures to
the camera process (:mod:`sim_bridge.serve_camera`) and send their CAMERA_TRIGGER, log
ground truth. :class:`~sim_bridge.clock.Pacer` keeps simulated time at ``speed`` x wall
time. SIGINT / SIGTERM stop it cleanly: the status (counters, modes, rates) is written
to the status file and printed as one JSON line on stdout. With ``link.signing_key``
everything sent is signed and unsigned / badly signed / replayed input is rejected
before the personality sees it (:mod:`companion.link.signing`, counted in ``signing``).
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import json
import os
import select
import signal
import sys
import time
from dataclasses import dataclass, field
from typing import IO, Any

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink.mavutil picks its dialect

import numpy as np
from pymavlink import mavutil

from companion.frames import R_to_quat_wxyz
from companion.link.signing import LinkSigning, is_signature_rejection, load_key
from sim_bridge.clock import Pacer
from sim_bridge.emulator import Emulator, FrameJob
from sim_bridge.emulator_config import EmulatorConfig
from sim_bridge.faults import DelayLine, LinkFaults
from sim_bridge.personality.common import Msg
from sim_bridge.world_config import WorldConfig

if os.environ.get("MAVLINK20") != "1":  # pragma: no cover
    raise RuntimeError("sim-bridge serve needs MAVLink 2: set MAVLINK20=1")


POLL_EVERY_WHEN_LATE = 4  # physics steps between socket polls when behind schedule


@dataclass
class ServeOptions:
    speed: float = 1.0
    duration_s: float | None = None  # simulated seconds, then exit (None: until stopped)
    quiet: bool = False
    lockstep: bool = False  # time advances only when the client answered (serve_lockstep)
    lockstep_timeout_s: float = 30.0  # wall s without an answer: lockstep ends, run free


@dataclass
class _Link:
    conn: Any
    tlog: Any  # companion.logs.tlog.TlogWriter | None
    up: DelayLine[Msg] = field(default_factory=DelayLine)
    down: DelayLine[bytes] = field(default_factory=DelayLine)

    def fd(self) -> int | None:
        fd = getattr(self.conn, "fd", None)
        return fd if isinstance(fd, int) and fd >= 0 else None

    def read(self) -> list[Msg]:
        out: list[Msg] = []
        for _ in range(64):  # bounded: never starve the physics
            try:
                data = self.conn.recv(65535)
            except OSError:
                self._tcp_reset()
                break
            if isinstance(data, bytes) and not data:  # b"": the TCP peer closed
                self._tcp_reset()
                break
            if not data:  # "": nothing to read
                break
            if isinstance(data, str):
                data = data.encode("latin-1")
            msgs = self.conn.mav.parse_buffer(data)
            if msgs:
                msgs = [m for m in msgs if not is_signature_rejection(m)]  # counted there
                out.extend(msgs)
                if self.tlog is not None:
                    for m in msgs:
                        if m.get_type() != "BAD_DATA" and not m.get_type().startswith("UNKNOWN_"):
                            self.tlog.write(m.get_msgbuf())
        return out

    def _tcp_reset(self) -> None:
        """tcpin: forget a closed client so that the next one can connect."""
        c = self.conn
        if isinstance(c, mavutil.mavtcpin) and c.port is not None:
            with contextlib.suppress(OSError):
                c.port.close()
            c.port = None
            c.fd = c.listen.fileno()

    def pack(self, msg: Msg) -> bytes:
        mav = self.conn.mav
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(buf)
        return buf

    def write(self, buf: bytes) -> None:
        with contextlib.suppress(OSError):
            self.conn.write(buf)
        if self.tlog is not None:
            self.tlog.write(buf)


class Serve:
    """The running emulator (construct, then :meth:`run`)."""

    def __init__(self, world: WorldConfig, cfg: EmulatorConfig, opts: ServeOptions) -> None:
        self.world, self.cfg, self.opts = world, cfg, opts
        key = load_key(cfg.link.signing_key, "link.signing_key") if cfg.link.signing_key \
            else None
        self.emu = Emulator(world, cfg)
        self.counters = self.emu.personality.counters
        a = cfg.autopilot
        conn = mavutil.mavlink_connection(cfg.url, source_system=a.system_id,
                                          source_component=a.component_id,
                                          dialect="ardupilotmega", autoreconnect=True)
        conn.mav.robust_parsing = True
        self.signing = LinkSigning(conn, key, cfg.link.signing_link_id) if key else None
        tlog = None
        if cfg.link.tlog:
            from companion.logs.tlog import TlogWriter

            clock = time.time
            if opts.lockstep:  # stamped in simulated time (UNIX time at start + t_s): the
                # wall clock of a lockstep run is the machine's speed, not the flight's
                t_unix0 = time.time()

                def clock() -> float:
                    return t_unix0 + self.emu.t_s
            tlog = TlogWriter(cfg.link.tlog, append=False, clock_s=clock)
        self.link = _Link(conn, tlog)
        self.rng = self.emu.rng
        self.camera: Any = None
        self.stop_requested = False
        self.pending_frames: list[FrameJob] = []
        self.lock: Any = None  # serve_lockstep.LockstepStats while in lockstep
        self.pacer: Pacer | None = None
        self.truth = self._csv(cfg.status.truth_log, Emulator.TRUTH_HEADER)
        self.frames = self._csv(cfg.status.frames_log, (
            "seq", "t_capture_us", "published", "dropped", "frozen", "skipped", "x_m", "y_m",
            "z_m", "qw", "qx", "qy", "qz"))
        self.wall_start = time.monotonic()
        self.next_status_wall = self.wall_start
        self.next_truth_s = 0.0

    @staticmethod
    def _csv(path: str, header: tuple[str, ...]) -> tuple[IO[str], Any] | None:
        if not path:
            return None
        fh = open(path, "w", newline="", encoding="utf-8")  # noqa: SIM115 (closed in close())
        w = csv.writer(fh)
        w.writerow(header)
        return fh, w

    # --- start/stop ---------------------------------------------------------------

    def start_camera(self) -> None:
        if not self.cfg.camera.enabled:
            return
        from sim_bridge.serve_camera import CameraProcess, CameraSpec

        self.camera = CameraProcess(CameraSpec.of(self.cfg.camera, self.world.target))

    def _on_signal(self, signum: int, frame: object) -> None:
        self.stop_requested = True

    def status(self) -> dict[str, Any]:
        e, p = self.emu, self.emu.personality
        now = time.monotonic()
        wall = now - self.wall_start
        cam = self.camera
        return {
            "flavour": e.flavour, "mavlink_url": self.cfg.url,
            "camera_url": cam.url if cam else None, "t_s": round(e.t_s, 4),
            "wall_s": round(wall, 3), "speed": self.opts.speed,
            "real_time_factor": round(e.t_s / wall, 3) if wall > 0 else None,
            # simulated s the pacer gave up (stalls: the CPU could not keep --speed)
            "late_s": round(self.pacer.late_total_s, 3) if self.pacer else 0.0,
            "physics_steps": e.steps, "mode": p.mode_name, "armed": p.armed,
            "counters": self.counters.as_dict(),
            "signing": dict(self.signing.counts().as_dict(), link_id=self.signing.link_id,
                            fingerprint=self.signing.fingerprint) if self.signing else None,
            "mode_log": [[round(t, 4), m] for t, m in p.mode_log],
            "camera_render_ms_mean": round(cam.render_ms_total / cam.done, 3)
            if cam and cam.done else None,
            "lockstep": dataclasses.asdict(self.lock) if self.lock is not None else None,
        }

    def write_status(self) -> None:
        path = self.cfg.status.path
        if not path:
            return
        tmp = path + ".tmp"
        with open(tmp, "w", encoding="utf-8") as fh:
            json.dump(self.status(), fh, indent=1)
        os.replace(tmp, path)

    def close(self) -> None:
        if self.camera is not None:
            self.camera.stop()
            self.camera = None
        for f in (self.truth, self.frames):
            if f is not None:
                f[0].close()
        self.truth = self.frames = None
        self.write_status()
        if self.link.tlog is not None:
            self.link.tlog.close()
            self.link.tlog = None
        self.link.conn.close()

    # --- the loop -------------------------------------------------------------------

    def _send(self, msgs: list[Msg]) -> None:
        if not msgs:
            return
        f: LinkFaults = self.emu.faults.down
        t = self.emu.t_s
        for m in msgs:
            buf = self.link.pack(m)
            self.counters.packets_out += 1
            if f.outage or (f.loss_probability > 0.0 and self.rng.random() < f.loss_probability):
                self.counters.link_dropped_out += 1
                continue
            if f.latency_s > 0.0:
                self.link.down.push(t + f.latency_s, buf)
            else:
                self.link.write(buf)

    def _receive(self) -> None:
        self._take(self.link.read())

    def _take(self, msgs: list[Msg]) -> None:
        """Messages from the client through the up-link faults; due delayed traffic."""
        e = self.emu
        f: LinkFaults = e.faults.up
        t = e.t_s
        for m in msgs:
            if m.get_type() != "BAD_DATA" and (
                    f.outage or (f.loss_probability > 0.0
                                 and self.rng.random() < f.loss_probability)):
                self.counters.link_dropped_in += 1
                continue
            if f.latency_s > 0.0 and m.get_type() != "BAD_DATA":
                self.link.up.push(t + f.latency_s, m)
            else:
                self._send(e.handle(m))
        if len(self.link.up):
            for m in self.link.up.pop_due(t):
                self._send(e.handle(m))
        if len(self.link.down):
            for buf in self.link.down.pop_due(t):
                self.link.write(buf)

    def _camera(self, wait_s: float | None = None) -> int:
        """Captures due now (with their CAMERA_TRIGGER) and publications due now; the
        number of frames published. ``wait_s``: wait (up to that, wall) until each is
        published (lockstep) instead of handing it over."""
        if self.camera is None:
            return 0
        e = self.emu
        published = 0
        job = e.frame_due()
        if job is not None:
            if e.sends_camera_trigger():
                self._send([e.camera_trigger(job)])
            self.pending_frames.append(job)
        while self.pending_frames and self.pending_frames[0].t_publish_s <= e.t_s + 1e-9:
            j = self.pending_frames.pop(0)
            c = self.counters
            ok = j.drop or self.camera.submit(j)
            if not j.drop and ok:
                published += 1
                if wait_s is not None and not self.camera.wait_done(wait_s):
                    raise RuntimeError(f"camera: frame {j.seq} not rendered within "
                                       f"{wait_s:.0f} s")
            c.camera_frames += 1
            if j.drop:
                c.camera_frames_dropped += 1
            if not ok:
                c.camera_frames_skipped_overload += 1
            if self.frames is not None:
                q = R_to_quat_wxyz(np.array(j.R_WB).reshape(3, 3))
                self.frames[1].writerow([j.seq, j.time_usec, int(ok and not j.drop),
                                         int(j.drop), int(j.freeze), int(not ok),
                                         *(f"{x:.6f}" for x in (*j.p_W_m, *q))])
        return published

    def run(self) -> int:
        old = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            self.start_camera()
            if not self.opts.quiet:
                print("sim-bridge serve READY " + json.dumps({
                    "flavour": self.emu.flavour, "mavlink": self.cfg.url,
                    "camera": self.camera.url if self.camera else None,
                    "speed": self.opts.speed,
                    "signing_link_id": self.signing.link_id if self.signing else None}),
                    flush=True)
            if self.opts.lockstep:
                from sim_bridge.serve_lockstep import run_lockstep

                self.lock = run_lockstep(self)
            else:
                self._loop()
        finally:
            for s, h in old.items():
                signal.signal(s, h)
            st = self.status()
            self.close()
            if not self.opts.quiet:
                print("sim-bridge serve STATUS " + json.dumps(st), flush=True)
        return 0

    def _loop(self) -> None:
        e = self.emu
        pacer = self.pacer = Pacer(self.opts.speed, time.monotonic(), sim_start_s=e.t_s)
        if e.t_s == 0.0:
            self.wall_start = pacer.wall_start_s
        dur = self.opts.duration_s
        truth_dt = 1.0 / self.cfg.status.truth_rate_hz
        status_dt = self.cfg.status.period_s
        n = 0
        while not self.stop_requested and (dur is None or e.t_s < dur - 1e-9):
            now = time.monotonic()
            wait = pacer.wait_s(e.t_s, now)
            n += 1
            if wait > 0.0 or n % POLL_EVERY_WHEN_LATE == 0:
                # on schedule: sleep until due, waking for input; late: poll every few steps
                fd = self.link.fd()
                if fd is not None:
                    try:
                        select.select([fd], [], [], wait)
                    except (OSError, ValueError):
                        time.sleep(wait)
                elif wait > 0.0:
                    time.sleep(wait)
                self._receive()
            self._send(e.step())
            self._camera()
            if self.truth is not None and e.t_s + 1e-9 >= self.next_truth_s:
                self.truth[1].writerow(e.truth_row())
                self.next_truth_s += truth_dt
            if now >= self.next_status_wall:
                self.next_status_wall = now + status_dt
                if self.signing is not None:
                    self.signing.refresh_timestamp()
                self.write_status()
                for f in (self.truth, self.frames):
                    if f is not None:
                        f[0].flush()


def serve(world: WorldConfig, cfg: EmulatorConfig, opts: ServeOptions) -> int:
    s = Serve(world, cfg, opts)
    return s.run()


def main_error(msg: str) -> int:
    print(f"sim-bridge serve: error: {msg}", file=sys.stderr)
    return 2


__all__ = ["Serve", "ServeOptions", "serve"]
