"""Frames in the autopilot's clock (pure: no clocks read, the caller passes them in).

A measurement's capture time is the stream's ``X-Timestamp-Us`` (autopilot clock) when
present, else the driver's capture time (V4L2, local monotonic clock) mapped through the
clock map, else its local receive time mapped minus the configured latency
(``use_source_stamps`` False: always the last). The attitude at capture comes from the
attitude history by slerp; a frame newer than the newest attitude waits in a queue (the
MAVLink stream may lag the camera) for at most ``max_wait_s``.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.daemon.attitude import AttitudeHistory
from companion.daemon.measure import Measurement
from companion.link.clock import ClockMap


@dataclass(frozen=True, eq=False)
class SyncedFrame:
    t_cap_s: float  # capture time, autopilot clock
    bearings_B: NDArray[np.float64]  # body frame at capture
    R_WB_cap: NDArray[np.float64]  # attitude at capture
    seq: int
    rx_monotonic_s: float


class FrameSync:
    """Pairs frames with the attitude at their capture time.

    Frames wait in a short queue until the attitude history covers their capture time:
    with telemetry latency (a serial link, a loaded autopilot) the newest attitude can lag
    the camera by more than a frame period, and a single pending slot would then be
    overwritten by every new frame before it could be paired (no frame ever matched at
    40 ms of lag). :meth:`resolve` takes the newest queued frame the attitude covers and
    drops the older ones (superseded).
    """

    def __init__(self, hist: AttitudeHistory, use_source_stamps: bool, latency_s: float,
                 max_wait_s: float = 0.5, max_queued: int = 32) -> None:
        self.hist = hist
        self.use_source_stamps = use_source_stamps
        self.latency_s = latency_s
        self.max_wait_s = max_wait_s
        self.latest: SyncedFrame | None = None
        self.fresh = False  # a new frame not yet used by a setpoint
        self._pending: deque[tuple[float, Measurement]] = deque(maxlen=max_queued)
        self.miss = ""  # why the newest frame had no target ("" = seen)

    def add(self, m: Measurement, clock: ClockMap) -> str | None:
        """Take a new measurement; returns a line worth logging, if any."""
        if m.bearings_B is None:
            new = m.reason != self.miss
            self.miss = m.reason
            return f"target not seen: {m.reason}" if new else None
        self.miss = ""
        if not clock.synced:
            return None
        if m.capture_time_boot_us is not None and self.use_source_stamps:
            t_cap = m.capture_time_boot_us * 1e-6
        elif m.capture_monotonic_s is not None and self.use_source_stamps:
            t_cap = clock.boot_at(m.capture_monotonic_s)  # the driver's stamp (V4L2)
        else:
            t_cap = clock.boot_at(m.rx_monotonic_s) - self.latency_s
        if self._pending and t_cap <= self._pending[-1][0]:
            self._pending.clear()  # capture time went backwards: the stream restarted
        self._pending.append((t_cap, m))
        return self.resolve()

    def resolve(self) -> str | None:
        """Attach the attitude at capture to the newest frame the history covers."""
        newest = self.hist.newest_t_s
        if not self._pending or newest is None:
            return None
        covered = [k for k, (t, _) in enumerate(self._pending) if t <= newest]
        if not covered:
            t_cap, m = self._pending[0]
            if t_cap - newest > self.max_wait_s:
                self._pending.clear()
                return (f"frame {m.seq} dropped: capture {t_cap:.3f} s is "
                        f"{t_cap - newest:.3f} s past the newest attitude")
            return None
        k = covered[-1]
        t_cap, m = self._pending[k]
        for _ in range(k + 1):
            self._pending.popleft()
        try:
            R_cap = self.hist.at(t_cap)
        except ValueError as exc:
            return f"frame {m.seq} dropped: {exc}"
        assert m.bearings_B is not None
        self.latest = SyncedFrame(t_cap, m.bearings_B, R_cap, m.seq, m.rx_monotonic_s)
        self.fresh = True
        return None
