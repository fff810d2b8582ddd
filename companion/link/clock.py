"""Mapping the local monotonic clock to the autopilot's ``time_boot`` clock (pure).

Every autopilot message with ``time_boot_ms`` / ``time_usec`` and every TIMESYNC answer
gives a sample ``(local_s, boot_s)``. The autopilot clock may run at another rate than
the local one (an emulator's ``--speed``, crystal drift), so the map fits both an offset
and a rate: ``boot(local) = boot_ref + rate * (local - local_ref)``. The rate comes from
the samples of a sliding window (first vs newest), the offset from the newest sample
(messages are stamped when sent, so transport delay makes the map lag by that delay;
TIMESYNC's round trip bounds it). A jump backwards (autopilot reboot) resets the map.

A sample can lie (a corrupted packet whose CRC still matches, an autopilot bug):
:meth:`ClockMap.add_checked` refuses one that jumps back more than 1 s behind the newest
or more than ``JUMP_TOL_S`` (x the rate) ahead of the map's prediction, and counts it
(``rejected``); only ``JUMP_CONFIRM`` consecutive jumped samples that agree with each
other (the autopilot's clock really jumped: a reboot) move the map to the new time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

# Autopilot seconds (x the rate) ahead of the prediction that make a jump. Genuine samples
# lead the prediction by at most a sample period plus stamping jitter (a backlog makes
# them lag, not lead). Below the daemon's attitude_stale_s (0.2 s), so that a lie the map
# takes (and the genuine samples it then hides as out of order) cannot stale the stream.
JUMP_TOL_S = 0.15
JUMP_CONFIRM = 10  # consecutive agreeing jumped samples: the autopilot clock jumped


@dataclass(frozen=True)
class ClockSample:
    local_s: float
    boot_s: float


@dataclass(frozen=True)
class ClockMap:
    ref: ClockSample | None = None  # newest sample
    anchor: ClockSample | None = None  # oldest sample of the rate window
    rate: float = 1.0  # d boot / d local
    window_s: float = 5.0  # local seconds of history for the rate
    n: int = 0
    resets: int = 0
    rejected: int = 0  # samples refused by add_checked (jumps, non-finite)
    cand: ClockSample | None = None  # first of the consecutive jumped samples that agree
    cand_n: int = 0

    @property
    def synced(self) -> bool:
        return self.ref is not None

    def boot_at(self, local_s: float) -> float:
        """The autopilot time at a local instant (extrapolated from the newest sample)."""
        if self.ref is None:
            raise ValueError("no autopilot timestamp received yet")
        return self.ref.boot_s + self.rate * (local_s - self.ref.local_s)

    def local_at(self, boot_s: float) -> float:
        if self.ref is None:
            raise ValueError("no autopilot timestamp received yet")
        return self.ref.local_s + (boot_s - self.ref.boot_s) / self.rate

    def add(self, local_s: float, boot_s: float) -> ClockMap:
        if not (math.isfinite(local_s) and math.isfinite(boot_s)):
            return self
        s = ClockSample(local_s, boot_s)
        if self.ref is None or boot_s < self.ref.boot_s - 1.0:
            return ClockMap(s, s, 1.0, self.window_s, 1,
                            self.resets + (self.ref is not None), self.rejected)
        if boot_s < self.ref.boot_s:  # out-of-order message: keep the newest
            return self
        anchor = self.anchor if self.anchor is not None else s
        rate = self.rate
        span_l = local_s - anchor.local_s
        if span_l > 0.5:
            r = (boot_s - anchor.boot_s) / span_l
            if 0.01 < r < 1000.0:
                rate = r
        if span_l > self.window_s:  # slide the window: re-anchor on the previous ref
            anchor = self.ref
        return ClockMap(s, anchor, rate, self.window_s, self.n + 1, self.resets,
                        self.rejected)

    def plausible(self, local_s: float, boot_s: float) -> bool:
        """Not a jump: at most 1 s behind the newest sample and ``JUMP_TOL_S`` (x the
        rate) ahead of the prediction (always, before the first sample)."""
        if not (math.isfinite(local_s) and math.isfinite(boot_s)):
            return False
        if self.ref is None:
            return True
        ahead = JUMP_TOL_S * max(1.0, self.rate)
        return self.ref.boot_s - 1.0 <= boot_s <= self.boot_at(local_s) + ahead

    def add_checked(self, local_s: float, boot_s: float) -> tuple[ClockMap, bool]:
        """:meth:`add` a sample unless it is a jump; ``(map, accepted)``. A jump is
        counted in ``rejected``; ``JUMP_CONFIRM`` consecutive ones that agree with each
        other restart the map at the new time (``resets`` + 1, the rate kept)."""
        if self.plausible(local_s, boot_s):
            m = self.add(local_s, boot_s)
            return (replace(m, cand=None, cand_n=0) if m.cand is not None else m), True
        if not (math.isfinite(local_s) and math.isfinite(boot_s)):
            return replace(self, rejected=self.rejected + 1), False
        c, n = self.cand, 1
        tol = JUMP_TOL_S * max(1.0, self.rate)
        if c is not None and abs(boot_s - c.boot_s - self.rate * (local_s - c.local_s)) <= tol:
            n = self.cand_n + 1
        else:
            c = ClockSample(local_s, boot_s)
        if n >= JUMP_CONFIRM:
            s = ClockSample(local_s, boot_s)
            return ClockMap(s, s, self.rate, self.window_s, 1, self.resets + 1,
                            self.rejected), True
        return replace(self, cand=c, cand_n=n, rejected=self.rejected + 1), False
