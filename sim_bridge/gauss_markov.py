"""A first-order Gauss-Markov process per axis (pure; its own random stream): the slowly
wandering sensor errors of the simulator and the emulator (``sensing.attitude_error_*``,
``sensing.rate_error_*``)."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


class GaussMarkov:
    """Per axis a first-order Gauss-Markov process of std ``std`` (3) and correlation
    time ``tau_s`` (exact discretisation per step of ``dt_s``, started from its stationary
    distribution), from its own random stream ``stream`` of the seed."""

    def __init__(self, std: Array, tau_s: float, dt_s: float, seed: int, stream: int
                 ) -> None:
        self.std = np.asarray(std, dtype=float)
        self.off = not bool(np.any(self.std > 0.0))
        self.a = math.exp(-dt_s / tau_s)
        self.rng = np.random.default_rng([seed, stream])
        self.x = self.std * self.rng.standard_normal(3)

    def step(self) -> Array:
        self.x = self.a * self.x + self.std * math.sqrt(1.0 - self.a * self.a) \
            * self.rng.standard_normal(3)
        return self.x
