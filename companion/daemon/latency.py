"""The daemon's latency figures (pure: the caller passes the durations).

Per frame: received -> picked up by the control loop (JPEG decode, detection, bearings,
the wake-up), detection + bearings alone, and received -> the first SET_ATTITUDE_TARGET
computed from it on the wire. Bounded windows (the last ``window`` frames), so a flight
of any length keeps constant memory; printed at exit.
"""

from __future__ import annotations

from collections import deque

import numpy as np


class LatencyStats:
    def __init__(self, window: int = 20_000) -> None:
        self.e2e_s: deque[float] = deque(maxlen=window)
        self.proc_s: deque[float] = deque(maxlen=window)
        self.pick_s: deque[float] = deque(maxlen=window)

    def line(self) -> str | None:
        if not self.e2e_s or not self.proc_s:
            return None
        e, pr = np.asarray(self.e2e_s) * 1e3, np.asarray(self.proc_s) * 1e3
        pk = np.asarray(self.pick_s) * 1e3
        return (f"latency frame received -> setpoint sent: median {np.median(e):.1f} ms, "
                f"p99 {np.percentile(e, 99):.1f} ms ({e.size} frames); received -> picked "
                f"up by the loop (decode, detection, bearings) median {np.median(pk):.2f} "
                f"ms; detection + bearings median {np.median(pr):.2f} ms, p99 "
                f"{np.percentile(pr, 99):.2f} ms")
