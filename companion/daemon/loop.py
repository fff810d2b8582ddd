"""The daemon's loop: wait for input, drain it, tick on the newest data, keep the timers.

A mixin of :class:`companion.daemon.runner.Daemon` (edge code: select, the monotonic
clock). One pass (:meth:`LoopMixin._pass`) takes the newest camera result, runs a due
tick, and keeps the heartbeat, TIMESYNC and slow re-checks going. Where the messages come
from and what "now" is differs in one place only:

- on the wall clock (flight): wait on the link and the camera, drain the link;
- in lockstep (``--lockstep``, :mod:`companion.daemon.lockstep`): the messages up to the
  simulator's marker, with the daemon's clock at the marker's time, then the pass, then
  the answer. A pass is the same code either way.
"""

from __future__ import annotations

import contextlib
import select
import time
from dataclasses import replace
from typing import Any

from companion.daemon import lawrun
from companion.daemon.inbound import say as _log
from companion.daemon.lockstep import Lockstep
from companion.daemon.states import Phase
from companion.link.autopilot import ModeKind

#: the longest wait of the loop with nothing arriving: its timers (heartbeat 1 s,
#: TIMESYNC, re-checks 2 s, the attitude-stale tick 0.2 s, the watchdog) are at most this
#: late; every packet and camera result wakes it at once
IDLE_WAKE_S = 0.01
MAX_DRAIN = 500  # packets handled per pass before the pass runs (then the rest)


class LoopMixin:
    """The loop of the daemon (see the module docstring)."""

    ls: Lockstep | None
    _t_prev_it: float
    loop_max_gap_s: float
    _link_backlog: bool = False

    def _now(self) -> float:
        """The daemon's clock: monotonic wall time, or simulated time in lockstep."""
        return self.ls.now() if self.ls is not None else time.monotonic()

    def _now_ns(self) -> int:
        return self.ls.now_ns() if self.ls is not None else time.monotonic_ns()

    def _loop(self: Any) -> int:
        self._last_hb = self._last_ts = self._last_req = 0.0
        self._done_at: float | None = None
        if self.ls is not None:
            self.ls.ready()
        self.notify.ready(self.ms.phase.name)
        while True:
            if self.ls is not None and self.ls.active:
                msgs = self.ls.next_batch(self.stop_reason is not None)
                if not self.ls.active:
                    _log(f"lockstep left at t={self.ls.t_s:.3f}: {self.ls.left_reason}; "
                         "on the wall clock from here")
                for msg in msgs or ():
                    self._handle(msg, self._now())
                if self.ls.active and (line := self.ls.wait_frames(self.cam)):
                    _log(line)
            else:
                t_it = time.monotonic()
                if t_it - self._t_prev_it > self.loop_max_gap_s and self._t_prev_it > 0.0:
                    self.loop_max_gap_s = t_it - self._t_prev_it
                self._t_prev_it = t_it
                link_ready = self._wait(IDLE_WAKE_S) or self._link_backlog
                msg = self.link.recv() if link_ready else None
                n = 0
                while msg is not None:  # drain the backlog, then tick once on the newest data
                    self._handle(msg, self._now())
                    n += 1
                    msg = self.link.recv() if n < MAX_DRAIN else None
                self._link_backlog = n >= MAX_DRAIN  # more may wait in the parser's buffer
                self.max_drain = max(self.max_drain, n)
            code = self._pass(self._now())
            if self.ls is not None:
                if code is not None:
                    self.ls.goodbye()
                self.ls.answer(self.meas_count)
            if code is not None:
                return int(code)

    def _pass(self: Any, now: float) -> int | None:
        """Frames, a due tick, timers; the exit code when the daemon is done."""
        lk = self.rc.link
        if self.notify.watchdog_interval_s is not None:  # systemd's watchdog: wall time
            self.notify.ping(time.monotonic(), self.ms.phase.name)
        cnt, m = self.cam.latest()
        if cnt != self.meas_count and m is not None:
            self.meas_count = cnt
            if self.ls is not None:  # received "now" on the simulator's clock
                m = replace(m, rx_monotonic_s=now)
            self.lat.proc_s.append(m.process_s)
            self.lat.pick_s.append(now - m.rx_monotonic_s)
            line = self.sync.add(m, self.clock)
            if line:
                _log(line)
        line = self.sync.resolve()
        if line:
            _log(line)
        if self.sync.fresh and self.tick_due is None and not self.pull:
            self._pull_tick()
        if self.tick_due is not None:
            t_due, self.tick_due = self.tick_due, None
            self._tick(t_due, now)
        if now - self._last_hb >= 1.0:
            self._last_hb = now
            self.link.heartbeat()
        if now - self._last_ts >= lk.timesync_period_s:
            self._last_ts = now
            self.link.timesync(self._now_ns())
        if now - self._last_req >= 2.0 and self.clock.synced:
            self._last_req = now
            self._recheck(now)
        if self.clock.synced and self.next_tick is not None:
            t_now = self.clock.boot_at(now)
            if t_now >= self.next_tick + lk.attitude_stale_s:  # no attitude: tick anyway
                self._tick(t_now, now)
        if self.ms.phase is Phase.DONE:
            self._done_at = self._done_at or now
            if self.mode is not ModeKind.CONTROL or now - self._done_at > 3.0:
                _log(f"exit: {self.ms.cause}; {self.setpoints} setpoints sent; longest "
                     f"loop gap {1e3 * self.loop_max_gap_s:.0f} ms, largest backlog "
                     f"{self.max_drain} messages")
                if (ln := self.lat.line()) is not None:
                    _log(ln)
                if self.ls is not None:
                    _log(f"lockstep: {self.ls.syncs} sync points, {self.ls.frame_timeouts} "
                         "frame time-outs" + (f"; left: {self.ls.left_reason}"
                                              if not self.ls.active else ""))
                return 0
        if self.cam.error and self.ms.phase not in (Phase.SERVO, Phase.PRESTREAM,
                                                    Phase.ENGAGING):
            _log(f"error: {self.cam.error}")
            return 4
        return None

    def _wait(self: Any, timeout_s: float) -> bool:
        """Until a MAVLink packet or a camera result is ready, or ``timeout_s``; True
        when the link may have packets to read (its descriptor is readable, or it has
        none to wait on)."""
        fd = getattr(self.link.conn, "fd", None)
        if fd is None:  # no selectable link (e.g. some serial ports): poll the link
            msg = self.link.recv(timeout_s=timeout_s)
            if msg is not None:
                self._handle(msg, self._now())
            return True
        ready: list[int] = []
        with contextlib.suppress(OSError, ValueError):
            ready = select.select([fd, self.cam.wake_fd], [], [], timeout_s)[0]
        if self.cam.wake_fd in ready:  # no recv syscall on the loop's other wake-ups
            self.cam.clear_wake()
        return fd in ready

    def _pull_tick(self: Any) -> None:
        """A new frame ticks at once on the newest attitude instead of waiting for the
        next slot of the setpoint grid: that slot is taken early (so the rate stays
        ``rate_hz``), and only the imminent one (at most one tick per slot). When the
        newest attitude already ticked, the tick is at the autopilot clock's "now" (with
        that attitude, at most one ATTITUDE period old)."""
        t_att, nt = self.hist.newest_t_s, self.next_tick
        if t_att is None or nt is None or nt - t_att > 1.0 / self.c.rate_hz:
            return
        if self.last_tick is None or lawrun.tick_time_s(t_att) > self.last_tick:
            self.tick_due = t_att
            return
        t_now = self.clock.boot_at(self._now()) if self.clock.synced else t_att
        if t_now > self.last_tick + 1e-3:
            self.tick_due = min(t_now, t_att + self.rc.link.attitude_stale_s)
        else:
            self.pull = True

    def _recheck(self: Any, now: float) -> None:
        """Slow checks: stream rate, parameters, the safe mode's telemetry."""
        t = self.clock.boot_at(now)
        for st in self.prof.optional_streams():
            if t - self.seen_t.get(st.message, -1e9) > 3.0:
                self.link.request_interval(st)
        rate = self._att_rate()
        if rate is not None and rate < self.rc.link.attitude_rate_min_ratio * \
                self.rc.link.attitude_rate_hz:
            self.link.request_streams(self.prof, self.streams)
        if self.rc.link.hover_throttle == "param" and self.hover_throttle is None:
            self.link.param_request(self.prof.hover_param)
        # the vehicle's parameters change only for an engage the user asked for, and are
        # kept while the law flies
        if self.ms.engage_pending or self.engage_event or self.engage_flag or \
                self.ms.phase in (Phase.PRESTREAM, Phase.ENGAGING, Phase.SERVO):
            self._ensure_params(t)

    def _att_rate(self: Any) -> float | None:
        ts = self.att_times
        if len(ts) < 20 or ts[-1] - ts[0] < 0.5:
            return None
        return (len(ts) - 1) / (ts[-1] - ts[0])
