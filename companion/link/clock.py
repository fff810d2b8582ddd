"""Mapping the local monotonic clock to the autopilot's ``time_boot`` clock (pure).

Every autopilot message with ``time_boot_ms`` / ``time_usec`` and every TIMESYNC answer
gives a sample ``(local_s, boot_s)``. The autopilot clock may run at another rate than
the local one (an emulator's ``--speed``, crystal drift), so the map fits both an offset
and a rate: ``boot(local) = boot_ref + rate * (local - local_ref)``. The rate comes from
the samples of a sliding window (first vs newest), the offset from the newest sample
(messages are stamped when sent, so transport delay makes the map lag by that delay;
TIMESYNC's round trip bounds it). A jump backwards (autopilot reboot) resets the map.
"""

from __future__ import annotations

from dataclasses import dataclass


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
        s = ClockSample(local_s, boot_s)
        if self.ref is None or boot_s < self.ref.boot_s - 1.0:
            return ClockMap(s, s, 1.0, self.window_s, 1,
                            self.resets + (self.ref is not None))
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
        return ClockMap(s, anchor, rate, self.window_s, self.n + 1, self.resets)
