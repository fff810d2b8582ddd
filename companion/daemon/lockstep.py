"""``companion run --lockstep``: the daemon's side of the lockstep protocol (edge: sockets,
wall-clock time-outs). The protocol is :mod:`companion.link.lockstep`.

:class:`Lockstep` gathers the messages of one sync point (up to the simulator's marker),
holds the daemon's clock at the marker's time, waits for the camera frames the marker
announces, and sends the answer. Wall time appears only in its time-outs:

- no marker within ``first_timeout_s`` of the daemon's loop starting: the other end is
  not a lockstep simulator (a real autopilot, or ``sim-bridge serve`` without
  ``--lockstep``): :class:`LockstepError`, and the daemon exits without having sent a
  setpoint;
- no marker for ``timeout_s`` later on (the simulator stopped or died), or a stop
  signal while waiting: the daemon leaves lockstep and runs on the wall clock from the
  last marker's time, so its own monitors (stale attitude, lost heartbeat) act as they
  would in flight;
- announced frames that do not arrive within ``timeout_s``: it goes on without them and
  says so.
"""

from __future__ import annotations

import contextlib
import select
import time
from dataclasses import dataclass, field
from typing import Any

from companion.link import lockstep as proto


class LockstepError(RuntimeError):
    """The other end does not speak lockstep."""


@dataclass
class Lockstep:
    link: Any  # companion.link.mavlink_io.MavlinkLink
    first_timeout_s: float = 10.0
    timeout_s: float = 10.0
    t_s: float = 0.0  # the daemon's clock: the newest marker's time
    frames_announced: int = 0
    syncs: int = 0
    frame_timeouts: int = 0
    active: bool = True
    left_reason: str = ""
    _wall_at_leave: float = 0.0
    _pending: list[Any] = field(default_factory=list)

    def now(self) -> float:
        """The daemon's clock: simulated time in lockstep; after leaving it, the wall clock
        continuing from the last marker."""
        if self.active:
            return self.t_s
        return self.t_s + (time.monotonic() - self._wall_at_leave)

    def now_ns(self) -> int:
        return round(self.now() * 1e9)

    def ready(self) -> None:
        """The first answer: set up, start the simulator's time."""
        self._answer(0, 0)

    def next_batch(self, stopping: bool = False) -> list[Any] | None:
        """The messages up to the next marker (the marker not included); the clock moves
        to the marker's time. When lockstep is left (see the module docstring) the messages
        received so far, with :attr:`active` false; ``None`` when it was left before."""
        if not self.active:
            return None
        first = self.syncs == 0
        limit = self.first_timeout_s if first else self.timeout_s
        t0 = time.monotonic()
        fd = getattr(self.link.conn, "fd", None)
        while True:
            msg = self.link.recv()
            if msg is None:
                waited = time.monotonic() - t0
                if stopping and waited > 1.0:
                    return self._leave("stopping")
                if waited > limit:
                    if first:
                        raise LockstepError(
                            f"no lockstep marker (NAMED_VALUE_INT {proto.NAME!r}) within "
                            f"{limit:.0f} s: --lockstep needs `sim-bridge serve --lockstep` "
                            "on the other end, never a real autopilot")
                    return self._leave(f"no lockstep marker for {limit:.0f} s (the "
                                       "simulator stopped)")
                if fd is None:
                    time.sleep(0.001)
                else:
                    with contextlib.suppress(OSError, ValueError):
                        select.select([fd], [], [], 0.05)
                continue
            if proto.is_lockstep(msg):
                self.t_s = max(self.t_s, msg.time_boot_ms * 1e-3)
                self.frames_announced = int(msg.value)
                self.syncs += 1
                out, self._pending = self._pending, []
                return out
            self._pending.append(msg)

    def wait_frames(self, cam: Any) -> str | None:
        """Until the camera reader has delivered the announced frames; a line worth
        logging when they did not arrive in time."""
        if not self.active or cam.latest()[0] >= self.frames_announced:
            return None
        deadline = time.monotonic() + self.timeout_s
        while cam.latest()[0] < self.frames_announced and cam.error is None:
            left = deadline - time.monotonic()
            if left <= 0.0:
                self.frame_timeouts += 1
                return (f"lockstep: frame {self.frames_announced} announced at "
                        f"t={self.t_s:.3f} did not arrive within {self.timeout_s:.0f} s")
            with contextlib.suppress(OSError, ValueError):
                select.select([cam.wake_fd], [], [], min(left, 0.05))
            cam.clear_wake()
        return None

    def goodbye(self) -> None:
        """The daemon stops: the simulator goes on without waiting (``value`` -1)."""
        if self.active:
            self._answer(round(self.t_s * 1e3), proto.LEAVING)
            self.active = False
            self.left_reason = "the daemon exits"

    def answer(self, frames_seen: int) -> None:
        if self.active:
            self._answer(round(self.t_s * 1e3), frames_seen)

    def _answer(self, t_ms: int, frames: int) -> None:
        with contextlib.suppress(OSError):
            self.link.conn.mav.send(proto.message(t_ms, frames))

    def _leave(self, why: str) -> list[Any]:
        self.active = False
        self.left_reason = why
        self._wall_at_leave = time.monotonic()
        out, self._pending = self._pending, []
        return out
