"""``sim-bridge serve --lockstep``: the emulator's loop when the client drives time (edge).

The protocol is :mod:`companion.link.lockstep`. Simulated time starts when the client's
first answer arrives; until then it stays at 0 s: the emulator sends a HEARTBEAT every
0.25 s (wall) so the client finds it, answers its requests at t = 0 and publishes the
frame captured at t = 0 at once (so the client's camera opens).

Then, at every physics step: the telemetry due at its time ``t``, the camera captures
and publications due at ``t`` (each published before going on), and, when anything was
sent or published (or every ``IDLE_SYNC_S`` when nothing was), a sync point: the marker,
then everything the client sends until its answer, through the up-link faults, handled
at ``t`` — the setpoint it computed from that telemetry applies from this step on, as
PX4's lockstep applies its simulator's actuator outputs. Then the physics step. The
marker and the answer are the protocol, not flight data: the link faults do not drop or
delay them.

With ``--speed N > 0`` time also never runs faster than N x wall time; ``--speed 0``
(the loopback's default in lockstep) as fast as both processes allow. When the client
says it leaves (it exits), or gives no answer within ``lockstep_timeout_s`` (wall: gone
or stuck), the emulator says so and runs free (:meth:`sim_bridge.serve.Serve._loop`)
from that time on, at ``--speed`` (real time when that was 0).
"""

from __future__ import annotations

import dataclasses
import select
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

from companion.link import lockstep as proto
from sim_bridge.clock import Pacer
from sim_bridge.personality.common import Msg

if TYPE_CHECKING:
    from sim_bridge.serve import Serve

IDLE_SYNC_S = 0.010  # sim s: a sync point at least this often, so the client's clock moves
PRELOCK_HEARTBEAT_S = 0.25  # wall s between HEARTBEATs while waiting for the client
CAMERA_WAIT_S = 30.0  # wall s for the camera process to render one frame


@dataclass
class LockstepStats:
    """Reported in the status file / STATUS line (``lockstep``)."""

    locked: bool = False  # the client's first answer arrived
    syncs: int = 0
    frames_published: int = 0
    wait_wall_s: float = 0.0  # wall time spent waiting for answers
    free_from_s: float | None = None  # simulated time lockstep ended
    free_reason: str = ""  # why: the client left, or did not answer


def run_lockstep(s: Serve) -> LockstepStats:
    st = LockstepStats()
    s.lock = st
    e = s.emu
    if not _prelock(s, st):
        return st
    pacer = s.pacer = Pacer(s.opts.speed, time.monotonic())
    s.wall_start = pacer.wall_start_s
    dur = s.opts.duration_s
    truth_dt = 1.0 / s.cfg.status.truth_rate_hz
    next_idle = 0.0
    while not s.stop_requested and (dur is None or e.t_s < dur - 1e-9):
        now = time.monotonic()
        wait = pacer.wait_s(e.t_s, now)
        if wait > 0.0:
            time.sleep(wait)
        t = e.t_s
        out = e.telemetry()
        s._send(out)
        n = s._camera(wait_s=CAMERA_WAIT_S)
        st.frames_published += n
        if out or n or t + 1e-9 >= next_idle:
            next_idle = t + IDLE_SYNC_S
            why = _sync(s, st, t)
            if why:
                st.free_from_s = t
                st.free_reason = why
                print(f"sim-bridge serve: lockstep ends at t={t:.3f} s: {why}; running free "
                      f"from here at {s.opts.speed or 1.0:g}x", flush=True)
                e.advance()
                if s.opts.speed <= 0.0:  # nobody waits on us now: real time, not a spin
                    s.opts.speed = 1.0
                s._loop()
                return st
        e.advance()
        if s.truth is not None and e.t_s + 1e-9 >= s.next_truth_s:
            s.truth[1].writerow(e.truth_row())
            s.next_truth_s += truth_dt
        if now >= s.next_status_wall:
            s.next_status_wall = now + s.cfg.status.period_s
            if s.signing is not None:
                s.signing.refresh_timestamp()
            s.write_status()
            for f in (s.truth, s.frames):
                if f is not None:
                    f[0].flush()
    return st


def _prelock(s: Serve, st: LockstepStats) -> bool:
    """Time stays at 0 until the client's first answer; False when stopped before."""
    e = s.emu
    job = e.frame_due() if s.camera is not None else None
    if job is not None:  # the t = 0 capture, published now: the client's camera opens
        s.pending_frames.append(dataclasses.replace(job, t_publish_s=e.t_s))
        st.frames_published += s._camera(wait_s=CAMERA_WAIT_S)
    next_hb = 0.0
    while not s.stop_requested:
        now = time.monotonic()
        if now >= next_hb:
            next_hb = now + PRELOCK_HEARTBEAT_S
            s._send([e.personality.heartbeat(e.view())])
        _wait_readable(s, 0.05)
        msgs = s.link.read()
        if any(proto.is_lockstep(m) for m in msgs):
            for m in msgs:
                if not proto.is_lockstep(m):
                    s._send(e.handle(m))
            st.locked = True
            return True
        for m in msgs:
            s._send(e.handle(m))
    return False


def _sync(s: Serve, st: LockstepStats, t_s: float) -> str:
    """Marker at ``t_s``, then the client's traffic until its answer; why lockstep ends
    ("" when it goes on: answered, or stopping)."""
    t_ms = round(t_s * 1e3)
    s._take([])  # delayed traffic due by now goes out before the marker
    s.link.write(s.link.pack(proto.message(t_ms, st.frames_published)))
    st.syncs += 1
    w0 = time.monotonic()
    try:
        while not s.stop_requested:
            msgs = s.link.read()
            answered = [m for m in msgs if proto.is_lockstep(m) and m.time_boot_ms >= t_ms]
            s._take([m for m in msgs if not proto.is_lockstep(m)])
            if any(m.value == proto.LEAVING for m in answered):
                return "the client left lockstep (it stopped)"
            if answered:
                return ""
            if time.monotonic() - w0 > s.opts.lockstep_timeout_s:
                return (f"no answer within {s.opts.lockstep_timeout_s:g} s (wall): the "
                        "client is gone or stuck")
            if not msgs:
                _wait_readable(s, 0.05)
        return ""
    finally:
        st.wait_wall_s += time.monotonic() - w0


def _wait_readable(s: Serve, timeout_s: float) -> None:
    fd = s.link.fd()
    if fd is None:
        time.sleep(min(timeout_s, 0.001))
        return
    try:
        select.select([fd], [], [], timeout_s)
    except (OSError, ValueError):
        time.sleep(min(timeout_s, 0.001))


__all__ = ["LockstepStats", "Msg", "run_lockstep"]
