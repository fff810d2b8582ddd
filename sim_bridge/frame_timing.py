"""When a captured camera frame reaches the controller: the ``sensing`` timing model that
``sim-bridge simulate`` and the emulator (``sim-bridge serve``) share.

Each frame is delivered ``camera_latency_s + U(0, camera_latency_jitter_s)`` after its
capture, or lost with probability ``frame_drop_prob``. Frames stay in capture order: a
late frame holds back the ones captured after it (a camera stream, MJPEG over TCP, does
not overtake), so a jittered stream delivers bursts after a late frame. The draws come
from their own generator seeded by the run's seed, so a run without jitter and drops draws
nothing and is unchanged, and a run with them is reproducible.
"""

from __future__ import annotations

import numpy as np

from sim_bridge.world_config import SensingParams

#: the timing generator's stream, apart from the run's other draws (noise, faults)
_STREAM = 0x7151


class FrameTiming:
    """The delivery schedule of one camera stream (see the module docstring)."""

    def __init__(self, sensing: SensingParams, seed: int) -> None:
        self.latency_s = sensing.camera_latency_s
        self.jitter_s = sensing.camera_latency_jitter_s
        self.drop_prob = sensing.frame_drop_prob
        self.rng = np.random.default_rng([int(seed), _STREAM])
        self._last_deliver_s = -np.inf

    def deliver_at(self, t_capture_s: float) -> float | None:
        """The delivery time of a frame captured at ``t_capture_s`` (captures in
        increasing order), or None if it is lost."""
        if self.drop_prob > 0.0 and self.rng.random() < self.drop_prob:
            return None
        lat = self.latency_s
        if self.jitter_s > 0.0:
            lat += self.jitter_s * self.rng.random()
        t = max(t_capture_s + lat, self._last_deliver_s)
        self._last_deliver_s = t
        return t
